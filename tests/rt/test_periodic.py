"""The periodic loop: absolute deadlines, skipped periods after a stall, phase kept, statistics."""

from __future__ import annotations

import itertools
import time

import pytest

from rt_pipeline.rt.clock import RealClock, SimClock
from rt_pipeline.rt.periodic import LoopOptions, PeriodicLoop, configure_current_thread
from rt_pipeline.rt.stats import Histogram

pytestmark = pytest.mark.realtime  # wall-clock timing: `make test` runs it alone

PERIOD = 1_000_000


def test_sim_clock_loop_skips_missed_periods_and_keeps_phase() -> None:
    clock = SimClock(start_ns=5_000_123)
    loop = PeriodicLoop(LoopOptions(period_ns=PERIOD), clock, start_ns=6_000_123)
    deadlines: list[int] = []

    def step(deadline: int) -> None:
        deadlines.append(deadline)
        if len(deadlines) == 50:
            clock.advance(20_000_000)  # a 20 ms stall inside the tick
        else:
            clock.advance(100_000)

    stats = loop.run(step, lambda: len(deadlines) >= 200)
    assert stats.missed == 20
    assert stats.overruns == 1
    assert all((d - 6_000_123) % PERIOD == 0 for d in deadlines)  # on the grid: the phase is kept
    gaps = [b - a for a, b in itertools.pairwise(deadlines)]
    assert gaps.count(21 * PERIOD) == 1 and all(g in (PERIOD, 21 * PERIOD) for g in gaps)  # no catch-up burst
    assert stats.ticks == 200
    assert stats.lateness_us.max == 0.0  # a simulated clock is never late


def test_real_clock_loop_skips_an_injected_20ms_stall() -> None:
    configure_current_thread(LoopOptions())
    loop = PeriodicLoop(LoopOptions(period_ns=PERIOD))
    start = loop.next_deadline_ns
    deadlines: list[int] = []
    woke: list[int] = []

    def step(deadline: int) -> None:
        deadlines.append(deadline)
        woke.append(time.monotonic_ns())
        if len(deadlines) == 100:
            time.sleep(0.020)

    stats = loop.run(step, lambda: len(deadlines) >= 300)
    assert 20 <= stats.missed <= 80  # 20 for the stall; a loaded shared machine adds its own stalls
    assert all((d - start) % PERIOD == 0 for d in deadlines)
    i = 100  # the first tick after the stall runs at a deadline after the stall ended, not before
    assert deadlines[i] >= woke[i - 1] + 20_000_000 - PERIOD
    # no burst: a tick that follows the one before by less than half a period must itself be about on time.
    # (A late wake-up followed by an on-time one is not a burst; a backlog worked off is: every tick of it late.
    # A few are allowed for the shared machine preempting the loop between its wake-up and the timestamp.)
    burst = [(i, b - a, b - deadlines[i + 1]) for i, (a, b) in enumerate(itertools.pairwise(woke))
             if i >= 5 and b - a < PERIOD // 2 and b - deadlines[i + 1] > PERIOD // 2]
    assert len(burst) <= 3, burst
    assert stats.lateness_us.count == 300
    assert stats.lateness_us.quantile(0.5) < 10 * 1000  # generous: 10x the goal would be 1 ms


def test_options_are_validated() -> None:
    with pytest.raises(ValueError):
        LoopOptions(period_ns=0)
    with pytest.raises(ValueError):
        LoopOptions(period_ns=1000, spin_ns=1000)
    with pytest.raises(ValueError):
        LoopOptions(sched_fifo_priority=100)


def test_sleep_until_is_absolute() -> None:
    clock = RealClock()
    target = clock.now_ns() + 3_000_000
    clock.sleep_until(target)
    now = clock.now_ns()
    assert now >= target
    clock.sleep_until(now - 1_000_000)  # a deadline in the past returns at once
    assert clock.now_ns() - now < 2_000_000


def test_histogram_quantiles_are_within_a_bin() -> None:
    h = Histogram()
    for v in range(1, 10001):
        h.add(v / 10.0)  # 0.1 .. 1000 us uniformly
    assert h.count == 10000 and h.max == 1000.0 and h.min == 0.1
    for q in (0.5, 0.9, 0.99):
        assert h.quantile(q) == pytest.approx(q * 1000.0, rel=0.05)
    other = Histogram()
    other.add(5000.0)
    h.merge(other)
    assert h.max == 5000.0 and h.count == 10001


def test_loop_statistics_travel_as_a_health_message() -> None:
    from rt_pipeline.rt.periodic import health_message
    from rt_pipeline.wire.messages import Health, decode

    clock = SimClock()
    loop = PeriodicLoop(LoopOptions(period_ns=PERIOD), clock, start_ns=0)
    n = 0

    def step(_deadline: int) -> None:
        nonlocal n
        n += 1
        clock.advance(250_000 if n != 10 else 3_500_000)

    loop.run(step, lambda: n >= 100)
    msg = decode(health_message(loop.stats, 7, clock.now_ns(), state=2).encode())
    assert isinstance(msg, Health)
    assert (msg.seq, msg.ticks, msg.missed, msg.overruns, msg.state) == (7, 100, 3, 1, 2)
    assert msg.compute_max_us == pytest.approx(3500.0)
    assert msg.compute_p50_us == pytest.approx(250.0, rel=0.05)


HELPER_SCRIPT = r"""
import gc, json, os, threading
from rt_pipeline.rt.periodic import freeze_heap, raise_helper_threads
ready, done = threading.Event(), threading.Event()
tids = []
def helper():
    tids.append(threading.get_native_id()); ready.set(); done.wait()
t = threading.Thread(target=helper); t.start(); ready.wait()
garbage = [[]]; garbage[0].append(garbage)  # a cycle, unreachable once dropped
del garbage
notes = raise_helper_threads(7)
freeze_heap()
print(json.dumps({"notes": notes, "helper": os.sched_getscheduler(tids[0]),
                  "helper_priority": os.sched_getparam(tids[0]).sched_priority,
                  "main": os.sched_getscheduler(0), "fifo": os.SCHED_FIFO, "frozen": gc.get_freeze_count()}))
done.set(); t.join()
"""


def test_helper_threads_are_raised_and_the_heap_frozen() -> None:
    """In a process of its own (the test runner's threads stay as they are): every other thread goes to
    SCHED_FIFO at the given priority, the calling thread is left alone, and the start-up heap is frozen."""
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", HELPER_SCRIPT], capture_output=True, text=True, timeout=60,
                         check=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["main"] != r["fifo"]
    assert r["frozen"] > 1000
    if r["notes"]:  # not permitted here (no CAP_SYS_NICE): it says so instead
        assert "not raised" in r["notes"][0]
        pytest.skip(r["notes"][0])
    assert r["helper"] == r["fifo"] and r["helper_priority"] == 7


TRIM_SCRIPT = r"""
import json
import numpy as np
from rt_pipeline.rt.periodic import release_free_memory
def rss_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1]) / 1024
blocks = [np.ones(12_000) for _ in range(2_000)]  # 96 kB each: from the heap, below the mmap threshold
keep = blocks[::50]  # what stays alive pins the heap: freed memory is not handed back by itself
del blocks
before = rss_mb()
ok = release_free_memory()
print(json.dumps({"ok": ok, "before": before, "after": rss_mb(), "kept": len(keep)}))
"""


def test_release_free_memory_hands_a_fragmented_heap_back() -> None:
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", TRIM_SCRIPT], capture_output=True, text=True, timeout=60, check=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    if not r["ok"]:
        pytest.skip("no malloc_trim here (not glibc)")
    assert r["before"] - r["after"] > 100  # of the 188 MB freed, most goes back to the system
