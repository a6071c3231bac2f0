"""RISE joint controller of the two-link arm, with the encoder and velocity estimate of a Qmotor loop.

The two-link robot of the thesis's lab is "controlled by a RISE-based controller [23]" at 1 kHz (Jang 2012,
Section 5.1). RISE, the Robust Integral of the Sign of the Error (Xian, Dawson, de Queiroz and Chen, "A continuous
asymptotic tracking control strategy for uncertain nonlinear systems", IEEE TAC 49(7), 2004; Patre, MacKunis,
Makkar and Dixon, IEEE TCST 16(2), 2008, the thesis's [23]), per joint i::

    e1 = q_d - q                      tracking error
    e2 = e1_dot + alpha1 e1           first filtered error
    tau(t) = (ks + 1) e2(t) - (ks + 1) e2(0) + integral_0^t [(ks + 1) alpha2 e2 + beta sgn(e2)] ds

It needs no model: the integral of ``beta sgn(e2)`` learns the unknown, smooth disturbance (inertial, Coriolis,
friction torques) and the error converges asymptotically when beta exceeds a bound on the disturbance and its
derivative (Xian et al. 2004, Theorem 1). Patre et al. add an adaptive model feedforward Y_d theta_hat; here an
optional *fixed* model feedforward ``M(q_d) qdd_d + Vm(q_d, qd_d) qd_d + Fd qd_d + Fs tanh(k qd_d)`` from a
``TwoLinkParameters`` may be given (``feedforward_parameters``); it is OFF by default, and the default gains meet
the tracking goal without it.

Discrete implementation (1 kHz, as on the Qmotor PC): the integral is a rectangle rule that includes the present
sample; ``e1_dot = qd_d - qd_measured``; ``sgn(0) = 0``. The torque is clipped to ``+-torque_limit``; while a joint
is clipped, its integral stops growing in the clipped direction (conditional integration, so a saturation does
not wind the integral up). ``e2(0)`` is set by ``reset(e2_0)``, or, with ``reset()`` / a new controller, taken from
the first update (so that tau starts at zero, the RISE paper's choice).

Default gains (tuned in ``tests/hw_emulators/test_rise.py`` with the published plant, friction, encoder
quantisation and the filtered difference velocity; see that test for the measured RMS errors)::

    ks = (150, 20)  alpha1 = (15, 15) 1/s  alpha2 = (10, 10) 1/s  beta = (20, 4) N m  torque limit (240, 20) N m

ks is in N m s / rad (it multiplies e2 in rad/s), beta in N m. The torque limits are the ratings of the lab's
direct-drive switched-reluctance motors (240 N m base, 20 N m elbow) as recalled from the group's two-link papers,
not verified against a datasheet and not in the thesis; treat them as nominal. The tracked target paths need
well under 10 N m and 2 N m; the limits matter only for large initial errors. The gain margin is wide: with the
default filter the loop stays stable up to at least 10x ks (joint 2 limit-cycles at 20x).

Measurements (``Encoder``, ``DifferenceVelocityEstimator``): an incremental encoder on each joint (direct drive,
so joint angle = motor angle, no gear ratio), default 2^18 counts per revolution (24 urad; an assumption, the
thesis does not give it), and a backward difference of the measured angle through a first-order low-pass filter
(default cut-off 100 Hz), as a Qmotor loop computes joint velocities.

Pure module, plain floats; the per-tick arithmetic is in compiled kernels (``encoder_kernel``,
``difference_kernel``, ``rise_kernel``), which the two-link station also runs fused in one call.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from hw_emulators.models.compiled import kernel
from hw_emulators.models.two_link import TwoLinkParameters

Vec2 = tuple[float, float]

DEFAULT_KS: Vec2 = (150.0, 20.0)
DEFAULT_ALPHA1: Vec2 = (15.0, 15.0)
DEFAULT_ALPHA2: Vec2 = (10.0, 10.0)
DEFAULT_BETA: Vec2 = (20.0, 4.0)
DEFAULT_TORQUE_LIMIT: Vec2 = (240.0, 20.0)
DEFAULT_COUNTS_PER_REVOLUTION: tuple[int, int] = (2**18, 2**18)
DEFAULT_VELOCITY_CUTOFF_HZ: Vec2 = (100.0, 100.0)


def _pair(name: str, value: object, positive: bool = False, nonnegative: bool = False) -> Vec2:
    try:
        if isinstance(value, int | float):
            a = b = value
        else:
            a, b = value  # type: ignore[misc]
        out = (float(a), float(b))
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number or a pair of numbers (one per joint), got {value!r}") from None
    if positive and not (out[0] > 0.0 and out[1] > 0.0):
        raise ValueError(f"{name} must be > 0 for both joints, got {out}")
    if nonnegative and not (out[0] >= 0.0 and out[1] >= 0.0):
        raise ValueError(f"{name} must be >= 0 for both joints, got {out}")
    return out


class Encoder:
    """Incremental encoders on the two joints: the angle quantised down to whole counts.

    ``measure(q)`` returns ``floor(q / quantum) * quantum`` per joint (rad), quantum = 2 pi / counts per
    revolution; ``counts(q)`` the integer counts. ``offset_rad`` is the joint angle at which the counter reads 0
    (the angle at power-up / homing). Counter: ``reads``.
    """

    def __init__(self, counts_per_revolution: int | tuple[int, int] = DEFAULT_COUNTS_PER_REVOLUTION,
                 offset_rad: Vec2 = (0.0, 0.0)) -> None:
        cpr = _pair("counts_per_revolution", counts_per_revolution, positive=True)
        if cpr[0] != int(cpr[0]) or cpr[1] != int(cpr[1]):
            raise ValueError(f"counts_per_revolution must be whole numbers, got {counts_per_revolution!r}")
        self.counts_per_revolution = (int(cpr[0]), int(cpr[1]))
        self.quantum_rad: Vec2 = (2.0 * math.pi / cpr[0], 2.0 * math.pi / cpr[1])
        self._per_rad = (cpr[0] / (2.0 * math.pi), cpr[1] / (2.0 * math.pi))
        self.offset_rad = _pair("offset_rad", offset_rad)
        self.reads = 0

    def counts(self, q: Vec2) -> tuple[int, int]:
        return (math.floor((q[0] - self.offset_rad[0]) * self._per_rad[0]),
                math.floor((q[1] - self.offset_rad[1]) * self._per_rad[1]))

    @property
    def constants(self) -> tuple[float, ...]:
        """(offset 1, offset 2, counts per rad 1, 2, rad per count 1, 2): ``encoder_kernel``'s constants."""
        return (*self.offset_rad, *self._per_rad, *self.quantum_rad)

    def measure(self, q: Vec2) -> Vec2:
        """The joint angles (rad) the controller sees."""
        self.reads += 1
        return encoder_kernel(float(q[0]), float(q[1]), self.constants)


class DifferenceVelocityEstimator:
    """Joint velocities from a backward difference of measured angles, then a first-order low-pass filter.

    ``v_raw[k] = (q[k] - q[k-1]) / dt``; ``v[k] = v[k-1] + a (v_raw[k] - v[k-1])``, ``a = 1 - exp(-2 pi fc dt)``
    (the exact discretisation of ``1 / (s / (2 pi fc) + 1)`` for a held input). The first update only stores the
    angle and returns ``initial_velocity``. ``cutoff_hz = math.inf`` gives the raw difference; fc must be > 0.
    """

    def __init__(self, dt: float, cutoff_hz: float | Vec2 = DEFAULT_VELOCITY_CUTOFF_HZ,
                 initial_velocity: Vec2 = (0.0, 0.0)) -> None:
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0 s, got {dt}")
        fc = _pair("cutoff_hz", cutoff_hz, positive=True)
        self.dt = float(dt)
        self.cutoff_hz = fc
        self.gain: Vec2 = tuple(1.0 - math.exp(-2.0 * math.pi * f * dt) if math.isfinite(f) else 1.0
                                for f in fc)  # type: ignore[assignment]
        self._initial = _pair("initial_velocity", initial_velocity)
        self.reset()

    def reset(self, initial_velocity: Vec2 | None = None) -> None:
        if initial_velocity is not None:
            self._initial = _pair("initial_velocity", initial_velocity)
        self.velocity: Vec2 = self._initial
        self._previous: Vec2 | None = None
        self.updates = 0

    @property
    def last_measured(self) -> Vec2 | None:
        """The angles the next difference is taken from (None before the first)."""
        return self._previous

    def update(self, q_measured: Vec2) -> Vec2:
        """Feed the measured angles of this tick; returns the velocity estimate (rad/s)."""
        self.updates += 1
        prev = self._previous
        q1, q2 = q_measured
        self._previous = (q1, q2)
        if prev is None:
            return self.velocity
        self.velocity = difference_kernel(q1, q2, prev[0], prev[1], self.velocity[0], self.velocity[1],
                                          self.gain[0], self.gain[1], 1.0 / self.dt)
        return self.velocity

    def absorb(self, q_measured: Vec2, velocity: Vec2) -> None:
        """Take an update computed elsewhere (a fused tick, with ``difference_kernel`` when there was a previous
        angle): the angle fed and the estimate."""
        self.updates += 1
        if self._previous is not None:
            self.velocity = velocity
        self._previous = q_measured


@dataclass(frozen=True)
class RiseGains:
    """RISE gains per joint (see the module docstring for units and the tuned defaults)."""

    ks: Vec2 = DEFAULT_KS
    alpha1: Vec2 = DEFAULT_ALPHA1
    alpha2: Vec2 = DEFAULT_ALPHA2
    beta: Vec2 = DEFAULT_BETA


class RiseController:
    """Discrete RISE controller of Xian et al. 2004 / Patre et al. 2008 for the two joints (module docstring).

    ``update(q_d, qd_d, q_measured, qd_measured=None, qdd_d=None) -> tau``: with ``qd_measured=None`` the
    controller differentiates ``q_measured`` itself (``DifferenceVelocityEstimator`` with ``velocity_cutoff_hz``).
    ``qdd_d`` is needed only with a model feedforward. Counters: ``ticks``, ``saturations`` (ticks in which any
    joint was clipped), ``saturations_per_joint``, ``last_update_ns``. Last values: ``tau``, ``e1``, ``e2``,
    ``qd_estimate``.
    """

    def __init__(self, ks: float | Vec2 = DEFAULT_KS, alpha1: float | Vec2 = DEFAULT_ALPHA1,
                 alpha2: float | Vec2 = DEFAULT_ALPHA2, beta: float | Vec2 = DEFAULT_BETA, dt: float = 1e-3,
                 torque_limit: float | Vec2 = DEFAULT_TORQUE_LIMIT,
                 feedforward_parameters: TwoLinkParameters | None = None,
                 velocity_cutoff_hz: float | Vec2 = DEFAULT_VELOCITY_CUTOFF_HZ) -> None:
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0 s, got {dt}")
        self.gains = RiseGains(_pair("ks", ks, nonnegative=True), _pair("alpha1", alpha1, positive=True),
                               _pair("alpha2", alpha2, positive=True), _pair("beta", beta, nonnegative=True))
        self.dt = float(dt)
        self.torque_limit = _pair("torque_limit", torque_limit, positive=True)
        self.feedforward_parameters = feedforward_parameters
        self.velocity_estimator = DifferenceVelocityEstimator(dt, velocity_cutoff_hz)
        g = self.gains
        self._k = (g.ks[0] + 1.0, g.ks[1] + 1.0)
        self._k_alpha2 = (self._k[0] * g.alpha2[0], self._k[1] * g.alpha2[1])
        self.reset()

    def reset(self, e2_0: Vec2 | None = None) -> None:
        """Restart: zero the integral and the counters; e2(0) = ``e2_0``, or from the next update when None."""
        self._e2_0: Vec2 | None = None if e2_0 is None else _pair("e2_0", e2_0)
        self._integral = [0.0, 0.0]
        self.velocity_estimator.reset()
        self.tau: Vec2 = (0.0, 0.0)
        self.e1: Vec2 = (0.0, 0.0)
        self.e2: Vec2 = (0.0, 0.0)
        self.qd_estimate: Vec2 = (0.0, 0.0)
        self.ticks = 0
        self.saturations = 0
        self.saturations_per_joint = [0, 0]
        self.last_update_ns = 0

    @property
    def e2_0(self) -> Vec2 | None:
        return self._e2_0

    @property
    def integral(self) -> Vec2:
        """The present value of the integral term, N m."""
        return self._integral[0], self._integral[1]

    def update(self, q_d: Vec2, qd_d: Vec2, q_measured: Vec2, qd_measured: Vec2 | None = None,
               qdd_d: Vec2 | None = None) -> Vec2:
        """One control tick; returns the (clipped) joint torques tau, N m."""
        start = time.perf_counter_ns()
        if qd_measured is None:
            qd_measured = self.velocity_estimator.update(q_measured)
        self.qd_estimate = (qd_measured[0], qd_measured[1])
        f1 = f2 = 0.0
        ff = self.feedforward_parameters
        if ff is not None:
            if qdd_d is None:
                raise ValueError("a model feedforward needs qdd_d")
            f1, f2 = _model_torque(ff, q_d, qd_d, qdd_d)
        e20 = self._e2_0
        out = rise_kernel(q_d[0], q_d[1], qd_d[0], qd_d[1], q_measured[0], q_measured[1], qd_measured[0],
                          qd_measured[1], e20 is not None, *(e20 or (0.0, 0.0)), self._integral[0],
                          self._integral[1], self.constants, ff is not None, f1, f2)
        self.absorb(out, start)
        return self.tau

    @property
    def constants(self) -> tuple[float, ...]:
        """``rise_kernel``'s constants: alpha1 (2), beta (2), ks + 1 (2), (ks + 1) alpha2 (2), dt, torque limit (2)."""
        return (*self.gains.alpha1, *self.gains.beta, *self._k, *self._k_alpha2, self.dt, *self.torque_limit)

    def absorb(self, out: tuple, start_ns: int) -> None:
        """Take one tick's ``rise_kernel`` result: torques, integral, errors, e2(0), clipping counters."""
        u1, u2, i1, i2, e11, e12, e21, e22, e201, e202, clip1, clip2 = out
        self._e2_0 = (e201, e202)
        if clip1:
            self.saturations_per_joint[0] += 1
        if clip2:
            self.saturations_per_joint[1] += 1
        if clip1 or clip2:
            self.saturations += 1
        self._integral[0] = i1
        self._integral[1] = i2
        self.e1 = (e11, e12)
        self.e2 = (e21, e22)
        self.tau = (u1, u2)
        self.ticks += 1
        self.last_update_ns = time.perf_counter_ns() - start_ns


@kernel
def encoder_kernel(q1, q2, c):
    """``Encoder.measure``: each angle quantised down to whole counts from the offset; c = ``Encoder.constants``."""
    o1, o2, k1, k2, d1, d2 = c[0], c[1], c[2], c[3], c[4], c[5]
    return o1 + math.floor((q1 - o1) * k1) * d1, o2 + math.floor((q2 - o2) * k2) * d2


@kernel
def difference_kernel(q1, q2, p1, p2, v1, v2, g1, g2, inv_dt):
    """One step of ``DifferenceVelocityEstimator``: backward difference, then the first-order low-pass."""
    v1 += g1 * ((q1 - p1) * inv_dt - v1)
    v2 += g2 * ((q2 - p2) * inv_dt - v2)
    return v1, v2


@kernel
def rise_kernel(q_d1, q_d2, qd_d1, qd_d2, q1, q2, qd1, qd2, has_e20, e201, e202, integral1, integral2, c, has_ff,
                f1, f2):
    """One RISE tick (module docstring) on floats: (tau1, tau2, integral1, integral2, e1 (2), e2 (2), e2(0) (2),
    joint 1 clipped, joint 2 clipped); without ``has_e20`` this tick's e2 becomes e2(0). c =
    ``RiseController.constants``."""
    a1, a2, b1, b2, k1, k2, ka1, ka2, dt, lim1, lim2 = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], \
        c[9], c[10]
    e11 = q_d1 - q1
    e12 = q_d2 - q2
    e21 = qd_d1 - qd1 + a1 * e11
    e22 = qd_d2 - qd2 + a2 * e12
    if not has_e20:
        e201, e202 = e21, e22
    inc1 = dt * (ka1 * e21 + (b1 if e21 > 0.0 else -b1 if e21 < 0.0 else 0.0))
    inc2 = dt * (ka2 * e22 + (b2 if e22 > 0.0 else -b2 if e22 < 0.0 else 0.0))
    i1 = integral1 + inc1
    i2 = integral2 + inc2
    u1 = k1 * (e21 - e201) + i1
    u2 = k2 * (e22 - e202) + i2
    if has_ff:
        u1 += f1
        u2 += f2
    clip1 = clip2 = False
    if u1 > lim1 or u1 < -lim1:
        clip1 = True
        u1 = lim1 if u1 > 0.0 else -lim1
        if inc1 * u1 > 0.0:  # conditional integration: do not grow into the limit
            i1 = integral1
    if u2 > lim2 or u2 < -lim2:
        clip2 = True
        u2 = lim2 if u2 > 0.0 else -lim2
        if inc2 * u2 > 0.0:
            i2 = integral2
    return u1, u2, i1, i2, e11, e12, e21, e22, e201, e202, clip1, clip2


def _model_torque(p: TwoLinkParameters, q: Vec2, qd: Vec2, qdd: Vec2) -> Vec2:
    """M(q) qdd + Vm(q, qd) qd + Fd qd + Fs tanh(k qd) in plain floats (the feedforward)."""
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    m11 = p.p1 + 2.0 * p.p3 * c2
    m12 = p.p2 + p.p3 * c2
    h = p.p3 * s2
    k = p.static_friction_slope
    t1 = (m11 * qdd[0] + m12 * qdd[1] - h * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]) + p.fd[0] * qd[0]
          + p.fs[0] * math.tanh(k * qd[0]))
    t2 = m12 * qdd[0] + p.p2 * qdd[1] + h * qd[0] * qd[0] + p.fd[1] * qd[1] + p.fs[1] * math.tanh(k * qd[1])
    return t1, t2
