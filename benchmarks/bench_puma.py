"""Benchmark of one 1 ms tick of the emulated PUMA workstation: plant + PID + encoder read + velocity estimate.

    .venv/bin/python benchmarks/bench_puma.py [--ticks N] [--json PATH]

One tick = encoder read of the true joints, filtered backward-difference velocity, PID with gravity feedforward
g(q_desired), one plant step (AKB dynamics with friction, CRBA + RNE + Cholesky, leapfrog). The pieces are also
timed on their own, and so is the camera pose and twist from the measured joints (``camera_state_floats``) that
the device publishes. The desired motion is a slow sinusoid around ``DOWNWARD_START_Q``. The parts are the
classes, one call each; the loop runs them fused in one compiled call, ``PumaStation.update``, timed last on a
planned camera motion. Goal: that tick under 250 us median. Timings are per tick in microseconds
(time.perf_counter_ns), tight loop, no sleeping; this is a shared 2-core machine, so look at medians and p90.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import statistics
import time
from pathlib import Path

from hw_emulators.control.camera_motion import plan_camera_motion
from hw_emulators.control.pid import PUMA560_PID_GAINS, Puma560JointController
from hw_emulators.control.puma_station import PumaStation, PumaStationConfig
from hw_emulators.models.encoder import BackwardDifferenceVelocity, JointEncoders
from hw_emulators.models.puma560 import DEFAULT_TOOL, DOWNWARD_START_Q, Puma560Plant, camera_state_floats, tool_pose
from rt_pipeline.experiment.config import load_config

DT = 1e-3


def summary(samples_ns: list[int]) -> dict:
    s = sorted(samples_ns)
    return {"median_us": statistics.median(s) / 1e3, "p90_us": s[int(0.9 * (len(s) - 1))] / 1e3,
            "p99_us": s[int(0.99 * (len(s) - 1))] / 1e3, "n": len(s)}


def run(ticks: int) -> dict[str, dict]:
    plant = Puma560Plant(dt=DT, q0=DOWNWARD_START_Q)
    controller = Puma560JointController(DT, plant.dynamics.gravity_floats, PUMA560_PID_GAINS)
    encoders = JointEncoders()
    velocity = BackwardDifferenceVelocity(DT, PUMA560_PID_GAINS.velocity_cutoff_hz)
    velocity.reset(encoders.read(plant.q), (0.0,) * 6)
    amp, w = 0.05, 2 * math.pi * 0.2
    parts: dict[str, list[int]] = {k: [] for k in ("tick", "encoder", "velocity", "pid+gravity", "plant",
                                                   "camera_state")}
    q0 = DOWNWARD_START_Q
    perf = time.perf_counter_ns
    gc.collect()
    for k in range(ticks + 200):
        t = k * DT
        s, c = math.sin(w * t), math.cos(w * t)
        q_d = tuple(q + amp * s for q in q0)
        qd_d = (amp * w * c,) * 6
        t0 = perf()
        q_m = encoders.read(plant.q)
        t1 = perf()
        qd_m = velocity.update(q_m)
        t2 = perf()
        tau = controller.update(q_d, qd_d, q_m, qd_m)
        t3 = perf()
        plant.step(tau)
        t4 = perf()
        camera_state_floats(q_m, qd_m, DEFAULT_TOOL)
        t5 = perf()
        if k >= 200:  # warm-up
            parts["tick"].append(t4 - t0)
            parts["encoder"].append(t1 - t0)
            parts["velocity"].append(t2 - t1)
            parts["pid+gravity"].append(t3 - t2)
            parts["plant"].append(t4 - t3)
            parts["camera_state"].append(t5 - t4)
    out = {name: summary(v) for name, v in parts.items()}
    out["station"] = station_tick(ticks)
    return out


def station_tick(ticks: int) -> dict:
    """``PumaStation.update``, what the 1 kHz loop runs: the plan's sample and the parts above in one compiled
    call, with the two published camera poses; the camera moving as in Experiment I set 1."""
    cfg = load_config("exp1_set1")
    start = tool_pose(DOWNWARD_START_Q, DEFAULT_TOOL)
    plan = plan_camera_motion(cfg.camera_motion.twist, (ticks + 200) * DT, start, DOWNWARD_START_Q, DEFAULT_TOOL)
    station = PumaStation(PumaStationConfig(), plan)
    perf = time.perf_counter_ns
    samples = []
    gc.collect()
    for k, t in enumerate(plan.t[:ticks + 200]):
        t0 = perf()
        station.update(float(t))
        if k >= 200:
            samples.append(perf() - t0)
    return summary(samples)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=5000)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    results = run(args.ticks)
    print(f"PUMA 560 workstation tick, {args.ticks} ticks (us per tick)")
    print(f"{'part':<34}{'median':>9}{'p90':>9}{'p99':>9}")
    labels = {"tick": "tick = encoder+velocity+PID+plant", "encoder": "  encoder read (6 joints)",
              "velocity": "  velocity estimate", "pid+gravity": "  PID + gravity feedforward",
              "plant": "  plant step (FD + leapfrog)", "camera_state": "camera pose + twist (extra)",
              "station": "PumaStation.update (one kernel)"}
    for name, r in results.items():
        print(f"{labels[name]:<34}{r['median_us']:9.1f}{r['p90_us']:9.1f}{r['p99_us']:9.1f}")
    goal = 250.0
    ok = results["station"]["median_us"] < goal
    print(f"goal: PumaStation.update median < {goal:.0f} us: {'met' if ok else 'NOT met'}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
