"""Benchmark of one 1 ms tick of the emulated two-link station: trajectory sample, encoders, RISE (with its
filtered difference velocity) and one RK4 plant step.

    .venv/bin/python benchmarks/bench_two_link.py [--ticks N] [--json PATH]

Goal: median below 50 us per tick (the 1 kHz loop also has to publish state), for the station's tick
(``TwoLinkStation.update``: the parts in one compiled call after the reference), timed after the parts. Prints
the median and p90 of the whole tick and of each part, timed tick by tick with perf_counter_ns (the timer itself
costs well under 1 us).
This is a shared 2-core machine: medians are reliable, maxima are host noise.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from hw_emulators.control.rise import Encoder, RiseController
from hw_emulators.control.target_trajectory import CirclePath, JointTrajectory
from hw_emulators.control.two_link_station import TwoLinkStation, TwoLinkStationConfig
from hw_emulators.models.two_link import DEFAULT_PARAMETERS, TwoLinkPlant, workspace_centre


def quantile(samples: list[float], q: float) -> float:
    ordered = sorted(samples)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def bench(ticks: int, warmup: int = 500) -> dict:
    dt = 1e-3
    traj = JointTrajectory(CirclePath(workspace_centre(), 0.1, 0.75), DEFAULT_PARAMETERS, ramp_time_s=1.0)
    plant = TwoLinkPlant(DEFAULT_PARAMETERS, dt, traj.initial_joint_position)
    encoder = Encoder()
    controller = RiseController(dt=dt)
    clock = time.perf_counter_ns
    parts: dict[str, list[float]] = {"tick": [], "trajectory": [], "encoder": [], "rise+velocity": [], "plant": []}
    for k in range(warmup + ticks):
        t = k * dt
        t0 = clock()
        q_d, qd_d, _ = traj.sample(t)
        t1 = clock()
        q_measured = encoder.measure(plant.q)
        t2 = clock()
        tau = controller.update(q_d, qd_d, q_measured)
        t3 = clock()
        plant.step(tau)
        t4 = clock()
        if k >= warmup:
            parts["tick"].append((t4 - t0) / 1e3)
            parts["trajectory"].append((t1 - t0) / 1e3)
            parts["encoder"].append((t2 - t1) / 1e3)
            parts["rise+velocity"].append((t3 - t2) / 1e3)
            parts["plant"].append((t4 - t3) / 1e3)
    # the same loop without per-part timers, for the timer overhead
    start = clock()
    for k in range(ticks):
        t = (warmup + ticks + k) * dt
        q_d, qd_d, _ = traj.sample(t)
        plant.step(controller.update(q_d, qd_d, encoder.measure(plant.q)))
    untimed_mean = (clock() - start) / ticks / 1e3
    result = {name: {"median_us": statistics.median(s), "p90_us": quantile(s, 0.9), "p99_us": quantile(s, 0.99)}
              for name, s in parts.items()}
    result["tick_mean_without_part_timers_us"] = untimed_mean
    result["ticks"] = ticks
    result["saturations"] = controller.saturations
    # what the 1 kHz loop runs: the same parts in one compiled call after the reference
    station = TwoLinkStation(TwoLinkStationConfig(dt=dt, ramp_time_s=1.0), DEFAULT_PARAMETERS,
                             CirclePath(workspace_centre(), 0.1, 0.75))
    samples = []
    for k in range(warmup + ticks):
        t0 = clock()
        station.update(-1.0 + k * dt)
        if k >= warmup:
            samples.append((clock() - t0) / 1e3)
    result["station"] = {"median_us": statistics.median(samples), "p90_us": quantile(samples, 0.9),
                         "p99_us": quantile(samples, 0.99)}
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=5000)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    result = bench(args.ticks)
    print(f"two-link tick over {args.ticks} ticks (us):")
    for name in ("tick", "trajectory", "encoder", "rise+velocity", "plant", "station"):
        r = result[name]
        print(f"  {name:14s} median {r['median_us']:6.1f}  p90 {r['p90_us']:6.1f}  p99 {r['p99_us']:6.1f}")
    print(f"  loop mean without part timers: {result['tick_mean_without_part_timers_us']:.1f} us")
    goal = result["station"]["median_us"] < 50.0
    print(f"goal: station tick (TwoLinkStation.update, one kernel after the reference) median < 50 us: "
          f"{'met' if goal else 'NOT met'}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0 if goal else 1


if __name__ == "__main__":
    raise SystemExit(main())
