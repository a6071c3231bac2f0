"""Incremental joint encoders and the velocity estimate of a Qmotor-style 1 kHz loop (Jang 2012, Section 5.1).

Datasheet
=========
The PUMA 560's joint positions are read from incremental encoders on the motor shafts through a ServoToGo
board (Section 5.1), so the joint resolution is one count divided by the gear ratio::

    motor angle   = G q
    counts        = round(G q counts_per_rev / 2 pi)       (quadrature counts, round to nearest)
    q_measured    = counts 2 pi / (counts_per_rev G)
    resolution    = 2 pi / (counts_per_rev |G|)            rad at the joint

Rounding to the nearest count is a quadrature encoder whose count edges sit half a count either side of the
zero position: the error is within +-half a count and has zero mean (a truncating counter is the same encoder
with its zero shifted by half a count).

===============  ==========================================  =====================================================
parameter        default (joints 1..6)                       source
===============  ==========================================  =====================================================
counts_per_rev   1000, 800, 1000, 1000, 1000, 1000           quadrature counts per motor revolution: the PUMA 560
                                                             encoder table posted to comp.robotics (S. Graves,
                                                             4 Oct 1990, "Puma 560 encoders->degrees": 173.92,
                                                             239.59, 149.18, 211.21, 199.79, 2 x 106.51 counts
                                                             per joint degree) divided by |G| / 360 deg
gear_ratio       -62.6111, 107.815, -53.7063, 76.0364,       AKB 1986 via the Robotics Toolbox (see
                 71.923, 76.686                              ``hw_emulators.models.puma560``)
resolution       1.00e-4, 7.29e-5, 1.17e-4, 8.26e-5,         rad at the joint (0.0058, 0.0042, 0.0067, 0.0047,
                 8.74e-5, 8.19e-5                            0.0050, 0.0047 deg)
===============  ==========================================  =====================================================

Velocity. Qmotor has no tachometer input here: the joint velocity is the backward difference of the measured
angle, smoothed by a first-order low-pass filter (``BackwardDifferenceVelocity``)::

    d_k  = (q_k - q_(k-1)) / dt
    v_k  = v_(k-1) + a (d_k - v_(k-1)),    a = 1 - exp(-2 pi f_c dt)

(the exact discretisation of 1 / (1 + s / (2 pi f_c)) for a held input). At 1 kHz one count of joint 1 is a
0.1 rad/s step of the raw difference; the filter trades that quantisation noise against phase lag (at 50 Hz
cut-off: a = 0.27; delay at low frequency 3.2 ms for the filter plus half a tick for the difference).
When the host makes the emulator miss ticks, the next update spans n periods: dt becomes n dt in both lines
(the real elapsed time; differencing over the nominal dt would scale that sample's velocity by n).

Plain Python floats on tuples (per-tick code); pure module.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from hw_emulators.models.compiled import kernel

#: Quadrature counts per motor revolution of the PUMA 560 encoders (see the module docstring).
PUMA560_COUNTS_PER_REV: tuple[int, ...] = (1000, 800, 1000, 1000, 1000, 1000)
#: Gear ratios (motor turns per joint turn), AKB 1986 via the Robotics Toolbox.
PUMA560_GEAR_RATIO: tuple[float, ...] = (-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686)
#: Default cut-off of the velocity estimate's low-pass filter, Hz.
DEFAULT_VELOCITY_CUTOFF_HZ = 50.0


class Encoder:
    """One incremental encoder on a motor shaft geared to a joint: ``read(q) -> q_measured`` (rad).

    ``counts`` holds the last count read (an integer, signed like the motor angle); ``reads`` counts calls.
    """

    def __init__(self, counts_per_rev: int, gear_ratio: float) -> None:
        if int(counts_per_rev) != counts_per_rev or counts_per_rev <= 0:
            raise ValueError(f"counts_per_rev must be a positive integer, got {counts_per_rev!r}")
        if not math.isfinite(gear_ratio) or gear_ratio == 0.0:
            raise ValueError(f"gear_ratio must be finite and non-zero, got {gear_ratio!r}")
        self.counts_per_rev = int(counts_per_rev)
        self.gear_ratio = float(gear_ratio)
        self._counts_per_joint_rad = self.counts_per_rev * self.gear_ratio / (2.0 * math.pi)
        self._joint_rad_per_count = 1.0 / self._counts_per_joint_rad
        self.resolution_rad = abs(self._joint_rad_per_count)
        self.counts = 0
        self.reads = 0

    def read(self, q: float) -> float:
        """Quantised joint angle (rad) for the true joint angle ``q`` (rad)."""
        self.counts, q_m = quantize_kernel(float(q), self._counts_per_joint_rad, self._joint_rad_per_count)
        self.reads += 1
        return q_m


class JointEncoders:
    """Encoders of all joints: ``read(q) -> q_measured`` on tuples; defaults are the PUMA 560's six."""

    def __init__(self, counts_per_rev: Sequence[int] = PUMA560_COUNTS_PER_REV,
                 gear_ratio: Sequence[float] = PUMA560_GEAR_RATIO) -> None:
        if len(counts_per_rev) != len(gear_ratio):
            raise ValueError("counts_per_rev and gear_ratio need one entry per joint")
        self.encoders = tuple(Encoder(c, g) for c, g in zip(counts_per_rev, gear_ratio, strict=True))
        self._scale = tuple(e._counts_per_joint_rad for e in self.encoders)
        self._step = tuple(e._joint_rad_per_count for e in self.encoders)
        self.resolution_rad = tuple(e.resolution_rad for e in self.encoders)
        #: (counts per joint radian, joint radians per count) per joint: what ``quantize_kernel`` takes
        self.kernel_constants = (self._scale, self._step)
        self.counts: tuple[int, ...] = (0,) * len(self.encoders)
        self.reads = 0

    def read(self, q: Sequence[float]) -> tuple[float, ...]:
        read = [quantize_kernel(float(qi), s, st) for qi, s, st in zip(q, self._scale, self._step, strict=True)]
        self.absorb(tuple(c for c, _ in read))
        return tuple(q_m for _, q_m in read)

    def absorb(self, counts: tuple[int, ...]) -> None:
        """Take a read computed elsewhere (a fused tick, with ``quantize_kernel``): its counts."""
        self.counts = counts
        self.reads += 1


class BackwardDifferenceVelocity:
    """Velocity estimate from measured angles: backward difference + first-order low-pass (module docstring).

    ``update(q_measured)`` takes a float (one joint) or a sequence (several joints; the return is then a tuple)
    and returns the estimate. The first call only stores the angle and returns zero (or ``initial_velocity``).
    ``reset(q_measured, velocity)`` restarts it. Counter: ``updates``.
    """

    def __init__(self, dt: float, cutoff_hz: float = DEFAULT_VELOCITY_CUTOFF_HZ, n_joints: int | None = None
                 ) -> None:
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        if not cutoff_hz > 0.0:
            raise ValueError(f"cutoff_hz must be > 0, got {cutoff_hz}")
        self.dt = float(dt)
        self.cutoff_hz = float(cutoff_hz)
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * self.dt)
        self._inv_dt = 1.0 / self.dt
        self.n_joints = n_joints
        self._last: tuple[float, ...] | None = None
        self._v: tuple[float, ...] = (0.0,) * (n_joints or 1)
        self._scalar = False
        self.updates = 0

    @property
    def last_measured(self) -> tuple[float, ...] | None:
        """The measurement the next difference is taken from (None before the first)."""
        return self._last

    def reset(self, q_measured: float | Sequence[float] | None = None,
              velocity: float | Sequence[float] | None = None) -> None:
        if q_measured is None:
            self._last = None
        else:
            self._scalar = isinstance(q_measured, (int, float))
            self._last = (float(q_measured),) if self._scalar else tuple(float(v) for v in q_measured)
        if velocity is None:
            self._v = (0.0,) * (len(self._last) if self._last is not None else (self.n_joints or 1))
        else:
            self._v = (float(velocity),) if isinstance(velocity, (int, float)) else tuple(float(v) for v in velocity)
        self.updates = 0

    @property
    def velocity(self) -> tuple[float, ...]:
        return self._v

    def update(self, q_measured: float | Sequence[float], periods: int = 1) -> float | tuple[float, ...]:
        """``periods``: sample periods since the last update (> 1 after missed ones): the difference is over
        ``periods * dt`` and the filter's gain is that of the longer step."""
        scalar = isinstance(q_measured, (int, float))
        q = (float(q_measured),) if scalar else tuple(q_measured)
        last = self._last
        if last is None or len(last) != len(q):
            self._last = q
            self._scalar = scalar
            if len(self._v) != len(q):
                self._v = (0.0,) * len(q)
        else:
            a, inv_dt = self.gain(periods)
            self._v = tuple(filtered_difference_kernel(v, qi, qo, a, inv_dt)
                            for v, qi, qo in zip(self._v, q, last, strict=True))
            self._last = q
        self.updates += 1
        return self._v[0] if scalar else self._v

    def gain(self, periods: int = 1) -> tuple[float, float]:
        """(filter gain, 1 / time step) for an update ``periods`` sample periods after the last one."""
        if periods == 1:
            return self.alpha, self._inv_dt
        return 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * self.dt * periods), self._inv_dt / periods

    def absorb(self, q_measured: tuple[float, ...], velocity: tuple[float, ...]) -> None:
        """Take an update of a sequence, computed elsewhere (a fused tick, with ``filtered_difference_kernel``)
        after at least one earlier update: the angles fed and the estimate."""
        self._last, self._v, self._scalar = q_measured, velocity, False
        self.updates += 1


@kernel
def quantize_kernel(q, counts_per_rad, rad_per_count):
    """(count, measured angle) of one encoder: the count nearest ``q * counts_per_rad`` (halves up)."""
    n = math.floor(q * counts_per_rad + 0.5)
    return n, n * rad_per_count


@kernel
def filtered_difference_kernel(v, q, q_last, alpha, inv_dt):
    """One joint of ``BackwardDifferenceVelocity``: the difference over the step, through the low-pass."""
    return v + alpha * ((q - q_last) * inv_dt - v)
