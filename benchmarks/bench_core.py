"""Benchmarks of the maths kernels: one observer RK4 step, one gain design, and `rtp design` as a command.

    .venv/bin/python benchmarks/bench_core.py [--repeat N] [--json PATH]      (or: make bench)

Goals: observer step < 20 us, design < 0.2 s (build, solve and check, after imports), the command
< 3 s including interpreter start-up and imports. Timings are medians; this is a shared 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from rt_pipeline.core.design.lmi import DesignOptions, design_gains
from rt_pipeline.experiment.config import load_config
from rt_pipeline.experiment.estimators import make_estimator
from rt_pipeline.experiment.gains import choose_A

ROOT = Path(__file__).resolve().parents[1]


def bench_observer_step(repeat: int) -> dict:
    cfg = load_config("exp1_set1")
    observer = make_estimator(cfg, "lmi")
    observer.reset(0.0, (0.05, 0.1), 1.0 / 1.4)
    u = cfg.camera_motion.twist(0.0)
    y = (0.05, 0.1)
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        for _ in range(100):
            observer.rk4_step(1.0 / 300.0, y, y, y, u, u, u)
        samples.append((time.perf_counter_ns() - t0) / 100 / 1e3)
    frame = []
    t = 0.0
    for _ in range(repeat):
        t += 1.0 / 30.0
        observer.update(t, y, cfg.camera_motion.twist)
        frame.append(observer.last_update_ns / 1e3)
    return {"rk4_step_us": statistics.median(samples), "rk4_step_p90_us": sorted(samples)[int(0.9 * len(samples))],
            "frame_update_us (10 substeps, velocity per stage)": statistics.median(frame)}


def bench_design(repeat: int) -> dict:
    cfg = load_config("exp1_set1")
    A, D = choose_A(cfg), cfg.observer.D
    first_start = time.perf_counter()
    first = design_gains(A, D, DesignOptions(beta=0.02))
    first_s = time.perf_counter() - first_start
    assert first.feasible
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        assert design_gains(A, D, DesignOptions(beta=0.02)).feasible
        samples.append(time.perf_counter() - t0)
    return {"design_first_call_s": first_s, "design_s": statistics.median(samples),
            "design_max_s": max(samples)}


def bench_command(repeat: int) -> dict:
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "rt_pipeline", "design", "exp1_set1"], cwd=ROOT, check=True,
                       stdout=subprocess.DEVNULL)
        samples.append(time.perf_counter() - t0)
    return {"rtp_design_command_s": statistics.median(samples), "rtp_design_command_max_s": max(samples)}


GOALS = {"rk4_step_us": 20.0, "design_s": 0.2, "rtp_design_command_s": 3.0}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=50)
    parser.add_argument("--json", metavar="PATH")
    args = parser.parse_args()
    results: dict = {}
    results.update(bench_design(max(args.repeat // 5, 5)))  # first: its first call is the cold one
    results.update(bench_observer_step(max(args.repeat, 20)))
    results.update(bench_command(5))

    table = Table(title="rt_pipeline core benchmarks (median)")
    table.add_column("measure")
    table.add_column("value", justify="right")
    table.add_column("goal", justify="right")
    table.add_column("met")
    for key, value in results.items():
        goal = GOALS.get(key)
        table.add_row(key, f"{value:.4g}", "" if goal is None else f"< {goal:g}",
                      "" if goal is None else ("yes" if value < goal else "NO"))
    Console().print(table)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
