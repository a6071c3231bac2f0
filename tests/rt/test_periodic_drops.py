"""The periodic loop after a stall: the periods it missed are skipped and counted, never run as a catch-up burst,
whether the stall was in a step or in the sleep before one (a preempted loop wakes late). Simulated clock: no
wall-clock timing."""

from __future__ import annotations

import itertools

from rt_pipeline.rt.clock import SimClock
from rt_pipeline.rt.periodic import LoopOptions, PeriodicLoop

PERIOD = 1_000_000
START = 7_000_000


class _PreemptedClock(SimClock):
    """A simulated clock whose ``n``-th sleep wakes ``late_ns`` after its deadline (the loop preempted)."""

    def __init__(self, n: int, late_ns: int) -> None:
        super().__init__(start_ns=0)
        self.sleeps = 0
        self.n, self.late_ns = n, late_ns

    def sleep_until(self, deadline_ns: int) -> None:
        super().sleep_until(deadline_ns)
        self.sleeps += 1
        if self.sleeps == self.n:
            self.advance(self.late_ns)


def _run(clock: SimClock, ticks: int, stall_at: int | None = None, stall_ns: int = 0):
    loop = PeriodicLoop(LoopOptions(period_ns=PERIOD), clock, start_ns=START)
    served: list[tuple[int, int]] = []  # (deadline handed to the step, clock when the step ran)

    def step(deadline: int) -> None:
        served.append((deadline, clock.now_ns()))
        clock.advance(stall_ns if len(served) == stall_at else 100_000)

    stats = loop.run(step, lambda: len(served) >= ticks)
    return stats, served


def _assert_no_burst(served: list[tuple[int, int]]) -> None:
    deadlines = [d for d, _ in served]
    assert all((d - START) % PERIOD == 0 for d in deadlines)  # on the grid: the phase is kept
    assert all(b - a >= PERIOD for a, b in itertools.pairwise(deadlines))  # no deadline served twice or early
    assert all(0 <= now - d < PERIOD for d, now in served)  # each step gets the newest deadline, not a stale one


def test_a_late_wake_up_skips_the_missed_periods_and_the_step_gets_the_newest_deadline() -> None:
    clock = _PreemptedClock(n=50, late_ns=20_500_000)  # the 50th sleep ends 20.5 ms late
    stats, served = _run(clock, 200)
    assert stats.missed == 20 and stats.ticks == 200
    _assert_no_burst(served)
    gaps = [b[0] - a[0] for a, b in itertools.pairwise(served)]
    assert gaps.count(21 * PERIOD) == 1 and gaps.count(PERIOD) == 198
    assert stats.lateness_us.max == 20_500.0  # the wake-up's real lateness is kept in the statistics


def test_a_long_step_skips_the_missed_periods_without_a_burst() -> None:
    clock = SimClock(start_ns=0)
    stats, served = _run(clock, 200, stall_at=80, stall_ns=35_200_000)
    assert stats.missed == 35 and stats.overruns == 1 and stats.ticks == 200
    _assert_no_burst(served)
    assert stats.ticks + stats.missed == (served[-1][0] - START) // PERIOD + 1  # every period run or counted
