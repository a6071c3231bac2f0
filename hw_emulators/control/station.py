"""What both robot workstations' 1 kHz loops share: holding the torque through missed control periods, and
their counters (tracking error, held steps, timing). Pure: no I/O, no clock (perf_counter_ns only)."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

#: after a longer stall the plant skips the rest (a 50 ms hole is a fault, not jitter)
MAX_HELD_STEPS = 50


class StationBook:
    """Mixin for a station with ``self.plant.step(tau)`` and control period ``dt``."""

    def _init_book(self, dt: float) -> None:
        self._dt = dt
        self.ticks = 0
        self.tracking_error_max = 0.0  # rad, any joint
        self._tracking_sq = 0.0
        self.last_update_ns = 0
        self.max_update_ns = 0
        self._last_t: float | None = None
        self._held_torque: Sequence[float] = ()
        self.held_steps = 0
        self.stopping_since: float | None = None  # set by begin_stop: the arm is being brought to rest
        self._stop: tuple[float, tuple[float, ...], tuple[float, ...], tuple[float, ...]] | None = None

    def begin_stop(self, t: float, q_d: Sequence[float], qd_d: Sequence[float], deceleration: float) -> None:
        """From time t on, follow a controlled stop instead of the trajectory: every joint's desired velocity
        falls linearly from qd_d to zero at ``deceleration`` (rad/s^2), the desired position integrating it,
        then holds (a constant-deceleration stop, as a drive's quick-stop ramp). Once only."""
        if self._stop is not None:
            return
        if not deceleration > 0.0:
            raise ValueError(f"deceleration must be > 0, got {deceleration}")
        durations = tuple(abs(float(v)) / deceleration for v in qd_d)
        self._stop = (float(t), tuple(float(v) for v in q_d), tuple(float(v) for v in qd_d), durations)
        self.stopping_since = float(t)

    def _stop_setpoint(self, t: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        t0, q0, v0, durations = self._stop  # type: ignore[misc]
        tau = max(0.0, t - t0)
        q, qd = [], []
        for qi, vi, T in zip(q0, v0, durations, strict=True):
            if T <= 0.0 or tau >= T:
                q.append(qi + 0.5 * vi * T)
                qd.append(0.0)
            else:
                q.append(qi + vi * (tau - 0.5 * tau * tau / T))
                qd.append(vi * (1.0 - tau / T))
        return tuple(q), tuple(qd)

    def _catch_up(self, t: float) -> int:
        """The plant is physics: before the encoders are read at t, it advances through the control periods
        missed since the last tick with the last torque held, as a drive's DAC holds its output while the
        controller is late. Returns the periods since the last read (1 on time), so that velocity estimates
        difference over the time that really passed."""
        periods = 1 if self._last_t is None else min(max(1, round((t - self._last_t) / self._dt)),
                                                     MAX_HELD_STEPS)
        self._last_t = t
        for _ in range(periods - 1):
            self.plant.step(self._held_torque)
        self.held_steps += periods - 1
        return periods

    def _close_tick(self, q_d: Sequence[float], q_m: Sequence[float], start_ns: int) -> None:
        sq = 0.0
        worst = self.tracking_error_max
        for a, b in zip(q_d, q_m, strict=True):
            e = a - b
            sq += e * e
            if e > worst or -e > worst:
                worst = abs(e)
        self._tracking_sq += sq / len(q_m)
        self.tracking_error_max = worst
        self.ticks += 1
        elapsed = time.perf_counter_ns() - start_ns
        self.last_update_ns = elapsed
        self.max_update_ns = max(self.max_update_ns, elapsed)

    @property
    def tracking_error_rms(self) -> float:
        return math.sqrt(self._tracking_sq / self.ticks) if self.ticks else 0.0
