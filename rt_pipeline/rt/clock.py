"""Clocks: the real monotonic clock and a simulated one, behind one interface (the two runtimes).

``RealClock.sleep_until`` sleeps to an absolute CLOCK_MONOTONIC deadline with clock_nanosleep(TIMER_ABSTIME)
(libc, through ctypes), so a late wake-up never shifts the following deadlines; where libc is not reachable it
falls back to time.sleep of the remaining interval. ``SimClock`` jumps to the deadline at once: a lockstep run is
as fast as the computation and exactly repeatable.
"""

from __future__ import annotations

import ctypes
import os
import time
from typing import Protocol

from rt_pipeline.rt.libc import libc

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1


class Clock(Protocol):
    def now_ns(self) -> int: ...

    def sleep_until(self, deadline_ns: int) -> None: ...


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _load_clock_nanosleep():
    fn = getattr(libc(), "clock_nanosleep", None)
    if fn is None:
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.POINTER(_Timespec)]
    fn.restype = ctypes.c_int
    return fn


_clock_nanosleep = _load_clock_nanosleep() if os.name == "posix" else None


class RealClock:
    """CLOCK_MONOTONIC in integer nanoseconds (the clock every message's sample time is read from)."""

    def __init__(self) -> None:
        self._ts = _Timespec()

    @staticmethod
    def now_ns() -> int:
        return time.monotonic_ns()

    def sleep_until(self, deadline_ns: int) -> None:
        if _clock_nanosleep is not None:
            ts = self._ts
            ts.tv_sec, ts.tv_nsec = divmod(deadline_ns, 1_000_000_000)
            while _clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(ts), None) == 4:  # EINTR
                pass
            return
        remaining = deadline_ns - time.monotonic_ns()
        if remaining > 0:
            time.sleep(remaining / 1e9)


class SimClock:
    """Simulated time: ``sleep_until`` advances the clock to the deadline; ``advance`` moves it by hand."""

    def __init__(self, start_ns: int = 0) -> None:
        self._now = int(start_ns)

    def now_ns(self) -> int:
        return self._now

    def sleep_until(self, deadline_ns: int) -> None:
        if deadline_ns > self._now:
            self._now = int(deadline_ns)

    def advance(self, dt_ns: int) -> None:
        if dt_ns < 0:
            raise ValueError("simulated time does not run backwards")
        self._now += int(dt_ns)
