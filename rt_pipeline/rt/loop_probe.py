"""A bare periodic loop with nothing to do: what this host gives a 1 kHz loop, the baseline of the robots' loops.

The probe runs ``PeriodicLoop`` with an empty step and the robots' settings (SCHED_FIFO at
``realtime.fifo_priority`` where permitted, 1 ns timer slack, the PM QoS request when asked) and reports its
wake-up lateness and missed periods. ``rtp bench`` runs it beside the pipeline as ``baselines.loop``, so the
robots' lateness is judged against what the same host gave an empty loop at the same moment; ``rtp doctor``
runs it alone.

    python -m rt_pipeline.rt.loop_probe --seconds 10 [--fifo 50] [--cpu-latency-us 0] [--period-us 1000]

prints one JSON line: ``{"loop_probe": {"seconds", "period_us", "ticks", "missed", "missed_per_1000",
"lateness_us": {n, p50, p90, p99, p999, max}, "notes": [...]}}``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from collections.abc import Sequence

from rt_pipeline.rt.clock import RealClock
from rt_pipeline.rt.host import CpuLatencyRequest
from rt_pipeline.rt.periodic import LoopOptions, PeriodicLoop, configure_current_thread, freeze_heap

#: the first characters of the probe's output line
PREFIX = '{"loop_probe"'


def probe_loop(seconds: float, period_ns: int = 1_000_000, fifo_priority: int | None = None,
               cpu_latency_us: int = -1) -> dict:
    """Run the bare loop for ``seconds`` in the calling thread (its scheduling is changed: run it in a process
    of its own) and return its statistics (the module docstring's fields)."""
    latency = CpuLatencyRequest(cpu_latency_us)
    notes = configure_current_thread(LoopOptions(period_ns=period_ns, sched_fifo_priority=fifo_priority or None))
    if latency.note:
        notes.append(latency.note)
    freeze_heap()
    clock = RealClock()
    start = clock.now_ns() + 20_000_000
    loop = PeriodicLoop(LoopOptions(period_ns=period_ns), clock, start_ns=start)
    end = start + round(seconds * 1e9)
    try:
        stats = loop.run(lambda _deadline: None, lambda: loop.next_deadline_ns > end)
    finally:
        latency.close()
    periods = stats.ticks + stats.missed
    return {"seconds": seconds, "period_us": period_ns / 1e3, "ticks": stats.ticks, "missed": stats.missed,
            "missed_per_1000": 1000.0 * stats.missed / max(1, periods),
            "lateness_us": stats.lateness_us.percentiles(), "sched_fifo": fifo_priority or 0,
            "cpu_latency_request_us": cpu_latency_us if latency.latency_us >= 0 and not latency.note else None,
            "notes": notes}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rt_pipeline.rt.loop_probe",
                                     description="a bare periodic loop: wake-up lateness and missed periods")
    parser.add_argument("--seconds", type=float, default=10.0, help="how long (default 10)")
    parser.add_argument("--period-us", type=int, default=1000, help="the period (default 1000)")
    parser.add_argument("--fifo", type=int, default=0, help="SCHED_FIFO priority (default 0: normal)")
    parser.add_argument("--cpu-latency-us", type=int, default=-1,
                        help="hold a PM QoS CPU latency request while probing (default -1: none)")
    args = parser.parse_args(argv)
    if args.seconds <= 0 or args.period_us <= 0 or not 0 <= args.fifo <= 99:
        parser.error("--seconds and --period-us must be positive, --fifo 0..99")
    result = probe_loop(args.seconds, args.period_us * 1000, args.fifo or None, args.cpu_latency_us)
    print(json.dumps({"loop_probe": result}), flush=True)
    return 0


def run_probe_process(seconds: float, fifo_priority: int = 0, cpu_latency_us: int = -1,
                      period_us: int = 1000):
    """Start the probe as a child process (``subprocess.Popen``, stdout piped); ``read_probe`` takes its line."""
    return subprocess.Popen([sys.executable, "-m", "rt_pipeline.rt.loop_probe", "--seconds", str(seconds),
                             "--fifo", str(fifo_priority), "--cpu-latency-us", str(cpu_latency_us),
                             "--period-us", str(period_us)], stdout=subprocess.PIPE, text=True)


def read_probe(proc, timeout_s: float) -> dict:
    """The probe's statistics once its process has ended ({} if it printed none)."""
    out, _ = proc.communicate(timeout=timeout_s)
    for line in out.splitlines():
        if line.startswith(PREFIX):
            return json.loads(line)["loop_probe"]
    return {}


if __name__ == "__main__":
    raise SystemExit(main())
