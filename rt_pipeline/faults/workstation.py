"""The workstation process with the config's fault schedule applied to its inputs (``rtp soak``, fault tests).

    python -m rt_pipeline.faults.workstation --config RESOLVED.json --connect EP --serial URL

The same process as ``rt_pipeline.nodes.workstation``, whose frames and velocity samples pass through
``FaultyFrames`` and ``FaultyVelocities`` on ``faults.schedule``; the schedule's clock starts at the run's t0.
The launcher starts this module instead of the plain one when the config has a schedule.
"""

from __future__ import annotations

from collections.abc import Sequence

from rt_pipeline.experiment.config import ExperimentConfig
from rt_pipeline.faults.inputs import FaultyFrames, FaultyVelocities
from rt_pipeline.nodes import workstation
from rt_pipeline.wire.fault_schedule import parse_fault_schedule

MODULE = "rt_pipeline.faults.workstation"


def scheduled_faults(frames, velocities, cfg: ExperimentConfig) -> tuple[object, object]:
    """The inputs wrapped in the injectors of the config's schedule (their epoch is set when the run starts)."""
    plan = parse_fault_schedule(cfg.faults.schedule)
    if not plan:
        return frames, velocities
    return FaultyFrames(frames, plan, 0), FaultyVelocities(velocities, plan, 0)


def main(argv: Sequence[str] | None = None) -> int:
    return workstation.main(argv, wrap_inputs=scheduled_faults)


if __name__ == "__main__":
    raise SystemExit(main())
