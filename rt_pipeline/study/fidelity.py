"""Real-time fidelity: a real-time run's errors beside a lockstep run of the same config and seed.

The lockstep run is the same lab on a simulated clock (no scheduling, no transport delay), so it is what the
real-time run would give on a perfect host. Compared, per run:

- the sent-velocity error: RMS of the twist the PUMA sent over serial against the real camera's true twist
  (``velocity_rms_mps``, m/s), the input the observer integrates;
- the estimate's RMS error per axis after the settle time (``rms_m``).

Each real-time figure is given as a ratio to lockstep's; the goals are at most ``VELOCITY_GOAL`` for the
velocity and ``RMS_GOAL`` for each axis.
"""

from __future__ import annotations

import math
from pathlib import Path

from rt_pipeline.experiment.config import ExperimentConfig

VELOCITY_GOAL = 1.5
RMS_GOAL = 1.3


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 and math.isfinite(a) and math.isfinite(b) else float("nan")


def compare_summaries(realtime: dict, lockstep: dict) -> dict:
    """The fidelity figures of two run summaries (``RunAnalysis.summary()``)."""
    rt_v, ls_v = realtime["velocity_rms_mps"], lockstep["velocity_rms_mps"]
    axes = {}
    for axis in "xyz":
        a, b = realtime["rms_m"][axis], lockstep["rms_m"][axis]
        axes[axis] = {"realtime_m": a, "lockstep_m": b, "ratio": _ratio(a, b)}
    velocity = {"realtime_mps": rt_v, "lockstep_mps": ls_v, "ratio": _ratio(rt_v, ls_v)}
    met = velocity["ratio"] <= VELOCITY_GOAL and all(v["ratio"] <= RMS_GOAL for v in axes.values())
    return {"seed": realtime["seed"], "velocity_rms": velocity, "rms": axes,
            "goals": {"velocity_ratio": VELOCITY_GOAL, "rms_ratio": RMS_GOAL}, "met": bool(met)}


def lockstep_summary(cfg: ExperimentConfig, seed: int, recording: Path) -> dict:
    """Run ``cfg`` in lockstep with ``seed``, recorded at ``recording``; its summary."""
    # the lockstep runtime and the analysis: imported when a comparison is asked for
    from rt_pipeline.io.recorder import FRAME_TOPIC, read_recording
    from rt_pipeline.launch.lockstep import run_lockstep
    from rt_pipeline.study.analysis import analyse

    run_lockstep(cfg, seed=seed, recording=recording, notices=False)
    return analyse(read_recording(recording, skip=(FRAME_TOPIC,))).summary()


def fidelity_text(f: dict) -> str:
    """Three lines: the velocity error and the RMS per axis, real time beside lockstep, with ratios."""
    v = f["velocity_rms"]
    lines = [f"real time against lockstep (same config, seed {f['seed']}):",
             f"  sent velocity error {v['realtime_mps'] * 1e3:.2f} mm/s RMS against {v['lockstep_mps'] * 1e3:.2f} "
             f"({v['ratio']:.2f}x; goal at most {f['goals']['velocity_ratio']:g}x)",
             "  RMS " + ", ".join(f"{axis} {a['realtime_m'] * 1e3:.1f} mm against {a['lockstep_m'] * 1e3:.1f} "
                                 f"({a['ratio']:.2f}x)" for axis, a in f["rms"].items())
             + f" (goal at most {f['goals']['rms_ratio']:g}x each)"]
    return "\n".join(lines)
