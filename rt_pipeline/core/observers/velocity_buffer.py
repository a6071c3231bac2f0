"""Camera velocities at any time: the 30 Hz serial samples interpolated to the observer's substep times.

Frames and velocity samples come from different clocks' ticks (the camera's exposures, the PUMA's encoder
samples); the observer needs the velocity at the frame's exposure time. ``VelocityBuffer`` keeps the
last samples in time order and returns u(t) by linear interpolation between the two samples around t; before
the first sample it holds the first, after the last it holds the last (no extrapolation of a measured signal),
and ``age_ns(t)`` says how old the newest sample at or before t is (staleness). Pure; no I/O, no clock.
"""

from __future__ import annotations

import bisect
from collections import deque

Twist = tuple[float, float, float, float, float, float]
ZERO: Twist = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class VelocityBuffer:
    """Bounded, time-ordered camera twists; ``at(t_ns)`` interpolates; ``callable_s(t0_ns)`` adapts to the UIO."""

    def __init__(self, capacity: int = 256) -> None:
        self._t: deque[int] = deque(maxlen=capacity)
        self._u: deque[Twist] = deque(maxlen=capacity)
        self.added = 0
        self.out_of_order = 0

    def __len__(self) -> int:
        return len(self._t)

    def add(self, sample_time_ns: int, twist: Twist) -> bool:
        """Append a sample; one older than the newest is refused and counted (the stream is time-ordered)."""
        if self._t and sample_time_ns <= self._t[-1]:
            self.out_of_order += 1
            return False
        self._t.append(int(sample_time_ns))
        self._u.append(tuple(float(v) for v in twist))  # type: ignore[arg-type]
        self.added += 1
        return True

    @property
    def newest_ns(self) -> int | None:
        return self._t[-1] if self._t else None

    def age_ns(self, t_ns: int) -> int | None:
        """How old at t the newest sample at or before t is (None: none is): a frame inside a gap of the stream
        is stale even once the samples after the gap have come in."""
        ts = self._t
        if not ts or t_ns < ts[0]:
            return None
        if t_ns >= ts[-1]:
            return t_ns - ts[-1]
        return t_ns - ts[bisect.bisect_right(ts, t_ns) - 1]

    def at(self, t_ns: float) -> Twist:
        """u(t) by linear interpolation; held at the ends; zero when empty."""
        ts = self._t
        if not ts:
            return ZERO
        if t_ns <= ts[0]:
            return self._u[0]
        if t_ns >= ts[-1]:
            return self._u[-1]
        i = bisect.bisect_right(ts, t_ns)
        t0, t1 = ts[i - 1], ts[i]
        a = (t_ns - t0) / (t1 - t0)
        u0, u1 = self._u[i - 1], self._u[i]
        return (u0[0] + a * (u1[0] - u0[0]), u0[1] + a * (u1[1] - u0[1]), u0[2] + a * (u1[2] - u0[2]),
                u0[3] + a * (u1[3] - u0[3]), u0[4] + a * (u1[4] - u0[4]), u0[5] + a * (u1[5] - u0[5]))

    def callable_s(self, t0_ns: int):
        """u(t) with t in seconds since ``t0_ns`` (the observer's time base)."""
        return lambda t_s: self.at(t0_ns + t_s * 1e9)
