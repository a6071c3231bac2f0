"""Benchmark of lockstep runs: how much faster than real time each thesis set runs, as ``rtp run --mode lockstep``.

    .venv/bin/python benchmarks/bench_lockstep.py [--sets A,B] [--repeat N] [--no-record] [--json PATH]

Each run is what ``rtp run CONFIG --mode lockstep`` times as "run took": every component in one process on the
simulated clock, the recording written by its writer process (``--no-record``: the simulation alone, which shows
how much of a run the writer's share of the two cores costs). Start-up (imports, compiled kernels, the estimator's
design) is done once per set before the timed runs. Goal: at least 3x real time, a 9 s set in 3 s or
less. This is a shared 2-core machine whose speed varies over an hour by up to 2x: the "host" line times one
compiled PUMA gravity call (1.0 us on a quiet host) so that runs on different days can be compared.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
import timeit
from pathlib import Path

from hw_emulators.models.puma560 import DOWNWARD_START_Q, Puma560Dynamics
from rt_pipeline.experiment.config import list_experiments, load_config
from rt_pipeline.experiment.estimators import make_estimator
from rt_pipeline.launch.lockstep import prepare_lockstep, run_lockstep

GOAL_SPEED = 3.0


def host_probe_us() -> float:
    """Best of five: one compiled PUMA gravity evaluation, microseconds."""
    dynamics = Puma560Dynamics()
    q = tuple(DOWNWARD_START_Q)
    dynamics.gravity_floats(q)
    return min(timeit.repeat(lambda: dynamics.gravity_floats(q), number=20000, repeat=5)) / 20000 * 1e6


def bench_set(name: str, repeat: int, record: bool, out_dir: Path) -> dict:
    cfg = load_config(name)
    prepare_lockstep(cfg)
    times = []
    for k in range(repeat):
        recording = out_dir / f"{name}_{k}.mcap" if record else None
        estimator = make_estimator(cfg)  # its design is start-up, as in rtp run: before the clock starts
        start = time.perf_counter()
        run_lockstep(cfg, seed=0, recording=recording, estimator=estimator)
        times.append(time.perf_counter() - start)
        if recording is not None:
            recording.unlink(missing_ok=True)
    duration = cfg.experiment.duration_s
    median = statistics.median(times)
    return {"set": name, "duration_s": duration, "runs_s": times, "median_s": median,
            "speed": duration / median, "goal_met": duration / median >= GOAL_SPEED}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", default=",".join(list_experiments()), help="comma-separated set names")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--no-record", action="store_true", help="time the simulation without the recording")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")
    sets = [s for s in args.sets.split(",") if s]
    unknown = sorted(set(sets) - set(list_experiments()))
    if unknown:
        parser.error(f"unknown set(s) {', '.join(unknown)}; known: {', '.join(list_experiments())}")
    probe = host_probe_us()
    print(f"host: compiled gravity call {probe:.2f} us (1.0 on a quiet host); "
          f"{'simulation only' if args.no_record else 'with the recording'}, {args.repeat} runs per set")
    results = []
    with tempfile.TemporaryDirectory(prefix="rtp-bench-lockstep-") as tmp:
        for name in sets:
            r = bench_set(name, args.repeat, not args.no_record, Path(tmp))
            results.append(r)
            runs = " ".join(f"{t:.2f}" for t in r["runs_s"])
            print(f"{name:10s} {r['duration_s']:4.1f} s set: median {r['median_s']:.2f} s ({runs})  "
                  f"{r['speed']:.1f}x real time  goal >= {GOAL_SPEED:g}x: {'met' if r['goal_met'] else 'MISSED'}")
    if args.json is not None:
        args.json.write_text(json.dumps({"host_probe_us": probe, "record": not args.no_record, "results": results},
                                        indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
