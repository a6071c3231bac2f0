"""Loop statistics: fixed-bin histograms cheap enough to update every 1 ms tick.

A ``Histogram`` has log-spaced bins from 0.1 us to 1 s (plus an underflow and an overflow bin); ``add`` is one
``bisect`` and one list increment, no allocation. Quantiles are read from the bins (within one bin's width,
about 4 % here), which is what the health stream needs; benchmarks that want exact quantiles keep raw samples.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

_BINS_PER_DECADE = 60
_LOW_US = 0.1
_DECADES = 7  # 0.1 us .. 1 s
EDGES_US: tuple[float, ...] = tuple(
    _LOW_US * 10 ** (i / _BINS_PER_DECADE) for i in range(_DECADES * _BINS_PER_DECADE + 1)
)


class Histogram:
    """Counts of values (us) in log-spaced bins; exact count, sum, min and max."""

    __slots__ = ("count", "counts", "max", "min", "total")

    def __init__(self) -> None:
        self.reset()

    def add(self, value_us: float) -> None:
        self.counts[bisect.bisect_right(EDGES_US, value_us)] += 1
        self.count += 1
        self.total += value_us
        if value_us > self.max:
            self.max = value_us
        if value_us < self.min:
            self.min = value_us

    def quantile(self, q: float) -> float:
        """The q-quantile (0..1), interpolated within its bin (log-linear); NaN when empty."""
        if self.count == 0:
            return math.nan
        target = q * self.count
        running = 0
        for i, c in enumerate(self.counts):
            if c and running + c >= target:
                if i == 0:
                    return min(self.min, EDGES_US[0])
                if i == len(EDGES_US):
                    return self.max
                lo, hi = EDGES_US[i - 1], EDGES_US[i]
                frac = (target - running) / c
                value = lo * (hi / lo) ** frac
                return min(max(value, self.min), self.max)
            running += c
        return self.max

    def percentiles(self) -> dict[str, float]:
        """{n, p50, p90, p99, p999, max} (us), the layout of ``rtp bench``'s JSON."""
        return {"n": self.count, "p50": self.quantile(0.5), "p90": self.quantile(0.9), "p99": self.quantile(0.99),
                "p999": self.quantile(0.999), "max": self.max if self.count else math.nan}

    @property
    def mean(self) -> float:
        return self.total / self.count if self.count else math.nan

    def merge(self, other: Histogram) -> None:
        for i, c in enumerate(other.counts):
            self.counts[i] += c
        self.count += other.count
        self.total += other.total
        self.min = min(self.min, other.min)
        self.max = max(self.max, other.max)

    def reset(self) -> None:
        self.counts = [0] * (len(EDGES_US) + 1)
        self.count = 0
        self.total = 0.0
        self.min = math.inf
        self.max = -math.inf


@dataclass
class LoopStats:
    """What a periodic loop measures about itself: ticks, missed periods, overruns, wake-up lateness and compute."""

    ticks: int = 0
    missed: int = 0  # periods skipped after a stall (never run as a catch-up burst)
    overruns: int = 0  # ticks whose compute took longer than the period
    lateness_us: Histogram = field(default_factory=Histogram)  # wake-up time minus deadline
    compute_us: Histogram = field(default_factory=Histogram)

    def summary(self) -> dict[str, float]:
        return {
            "ticks": self.ticks, "missed": self.missed, "overruns": self.overruns,
            "lateness_p50_us": self.lateness_us.quantile(0.5), "lateness_p99_us": self.lateness_us.quantile(0.99),
            "lateness_max_us": self.lateness_us.max if self.lateness_us.count else math.nan,
            "compute_p50_us": self.compute_us.quantile(0.5), "compute_p99_us": self.compute_us.quantile(0.99),
            "compute_max_us": self.compute_us.max if self.compute_us.count else math.nan,
        }
