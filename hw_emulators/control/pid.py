"""Independent-joint PID of the PUMA 560 under Qmotor 3.0 (Jang 2012, Section 5.1: "A PID controller is employed
to control the six joints of the PUMA 560", 1 kHz, ServoToGo I/O).

Control law, per joint i, once per tick::

    e_i    = q_desired_i - q_measured_i
    I_i   += e_i dt                                (only while not saturated in the direction of e_i)
    tau_i  = tau_ff_i + kp_i e_i + ki_i I_i + kd_i (qd_desired_i - qd_measured_i)
    tau_i  = clamp(tau_i, -torque_limit_i, +torque_limit_i)

Anti-windup is conditional integration (clamping): when the unsaturated torque exceeds the limit and the error
would push it further out, the integrator holds; in addition ``|ki_i I_i|`` never exceeds the torque limit.
``qd_measured`` is what the loop can measure: the filtered backward difference of the encoder angles
(``hw_emulators.models.encoder``).

Default PUMA gains (``PUMA560_PID_GAINS``) and how they were chosen
--------------------------------------------------------------------
The thesis gives no gains. Each joint is modelled as its diagonal inertia M_ii (reflected motor inertia G^2 Jm
included; the largest value over the working poses, from ``Puma560Dynamics.mass_matrix``) under a PID, and the
three closed-loop poles are put at -omega_n = -60 rad/s: kp = 3 M omega^2, ki = M omega^3, kd = 3 M omega.

=====  =========  ============  ================  ==============  ===========
joint  M_ii       kp (N m/rad)  ki (N m/(rad s))  kd (N m s/rad)  limit (N m)
=====  =========  ============  ================  ==============  ===========
1      5.0        54000         1.080e6           900             97.6
2      7.6        82080         1.642e6           1368            186.4
3      1.2        12960         2.592e5           216             89.4
4      0.205      2214          4.428e4           36.9            24.2
5      0.182      1966          3.931e4           32.8            20.1
6      0.206      2225          4.450e4           37.1            21.3
=====  =========  ============  ================  ==============  ===========

Checks. (1) Discrete-time analysis of one joint (1 kHz zero-order hold, torque computed from the sample at the
start of the tick, velocity = backward difference low-passed at ``velocity_cutoff_hz`` = 50 Hz): slowest pole
|z| = 0.968, gain margin 7.7 at the design inertia and 3.9 if the true inertia is half of it (joint 1's M_11
varies from 2.7 to 5.3 kg m^2). (2) Closed loop with the full plant (AKB dynamics, Corke friction), quantised
encoders and the filtered differenced velocity (``tests/hw_emulators/test_encoder_pid.py``): on a camera motion
of 0.05 m/s and 0.05 rad/s (9 s, 0.5 s fade-in) the joint errors have RMS 0.008-0.027 mrad, stay below
0.22 mrad at the start (friction break-away) and below 0.08 mrad after the first second; no saturation. With
gravity feedforward off, the start transient of joint 3 grows to 0.33 mrad. The 50 Hz cut-off halves the torque
chatter that kd makes of the encoder quantisation (tick-to-tick torque change of joint 1: 12 N m rms, against
22 N m at 100 Hz) at the same tracking error. omega_n = 80 rad/s halves the start transient (0.11 mrad) and
raises the chatter by about 40 %.

Gravity feedforward is on by default (``gravity_feedforward=True``): Qmotor PUMA PID set-ups usually ran with
gravity compensation (the thesis does not say); the feedforward is g(q_desired) of the AKB model
(``Puma560Dynamics.gravity_floats``), so it is smooth (no encoder noise). With it off the integrators have to
carry the full gravity load (up to about 45 N m on joint 2) and the transients at the start are larger.

Torque limits: AKB 1986 Table 7 maximum joint torques 97.6, 186.4, 89.4, 24.2, 20.1, 21.3 N m (as quoted in
public robotics code; ``hw_emulators.models.puma560.AKB_MAX_JOINT_TORQUE_NM``).

Plain Python floats on tuples; pure module (``time.perf_counter_ns`` only for self-timing).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from hw_emulators.models.compiled import kernel


def _vec(name: str, value: Sequence[float] | float, n: int | None = None) -> tuple[float, ...]:
    if isinstance(value, (int, float)):
        if n is None:
            raise ValueError(f"{name}: a scalar needs the number of joints")
        value = (float(value),) * n
    out = tuple(float(v) for v in value)
    if (n is not None and len(out) != n) or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be {n if n is not None else 'n'} finite numbers, got {value!r}")
    return out


class JointPID:
    """PID for n joints with anti-windup and torque saturation (module docstring). Built once.

    Counters: ``ticks``, ``saturations`` (per joint, ticks at the torque limit), ``windup_holds`` (per joint,
    ticks the integrator was held), ``last_update_ns``. ``integral`` is the per-joint error integral (rad s).
    """

    def __init__(self, kp: Sequence[float], ki: Sequence[float], kd: Sequence[float],
                 torque_limit: Sequence[float], dt: float) -> None:
        self.kp = _vec("kp", kp)
        n = self.n = len(self.kp)
        self.ki = _vec("ki", ki, n)
        self.kd = _vec("kd", kd, n)
        self.torque_limit = _vec("torque_limit", torque_limit, n)
        if any(v < 0.0 for v in self.kp + self.ki + self.kd):
            raise ValueError("PID gains must be non-negative")
        if any(v <= 0.0 for v in self.torque_limit):
            raise ValueError("torque limits must be > 0")
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.dt = float(dt)
        # the integral term alone never exceeds the torque limit
        self._integral_cap = tuple(lim / k if k > 0.0 else 0.0 for lim, k in zip(self.torque_limit, self.ki,
                                                                                  strict=True))
        self.reset()

    def reset(self) -> None:
        n = self.n
        self.integral = [0.0] * n
        self.ticks = 0
        self.saturations = [0] * n
        self.windup_holds = [0] * n
        self.last_update_ns = 0
        self.last_error: tuple[float, ...] = (0.0,) * n
        self.last_tau: tuple[float, ...] = (0.0,) * n

    def update(self, q_desired: Sequence[float], qd_desired: Sequence[float], q_measured: Sequence[float],
               qd_measured: Sequence[float], tau_feedforward: Sequence[float] | None = None) -> tuple[float, ...]:
        """Joint torques (N m) for this tick."""
        t0 = time.perf_counter_ns()
        dt = self.dt
        integral = self.integral
        kp, ki, kd, lim, cap = self.kp, self.ki, self.kd, self.torque_limit, self._integral_cap
        has_ff = tau_feedforward is not None
        errors = tuple(q_desired[i] - q_measured[i] for i in range(self.n))
        tau, new_integral, held, saturated = zip(*(
            pid_joint_kernel(errors[i], qd_desired[i] - qd_measured[i], tau_feedforward[i] if has_ff else 0.0,
                             has_ff, integral[i], kp[i], ki[i], kd[i], lim[i], cap[i], dt) for i in range(self.n)),
            strict=True)
        self.absorb(tau, new_integral, errors, held, saturated, t0)
        return self.last_tau

    @property
    def constants(self) -> tuple[tuple[float, ...], ...]:
        """(kp, ki, kd, torque limit, integral cap, (dt,)): ``pid_joint_kernel``'s per-joint constants."""
        return self.kp, self.ki, self.kd, self.torque_limit, self._integral_cap, (self.dt,)

    def absorb(self, tau: tuple[float, ...], integral: tuple[float, ...], errors: tuple[float, ...],
               held: tuple[bool, ...], saturated: tuple[bool, ...], start_ns: int) -> None:
        """Take one tick's ``pid_joint_kernel`` results (computed here or in a fused tick) and count them."""
        self.integral[:] = integral
        for i in range(self.n):
            if held[i]:
                self.windup_holds[i] += 1
            if saturated[i]:
                self.saturations[i] += 1
        self.last_error = errors
        self.last_tau = tau
        self.ticks += 1
        self.last_update_ns = time.perf_counter_ns() - start_ns


@kernel
def pid_joint_kernel(e, e_dot, feedforward, has_feedforward, integral, kp, ki, kd, limit, cap, dt):
    """One joint of ``JointPID``: (torque, new integral, integrator held, torque clipped).

    The integral of e (rad s) is capped so that its term alone stays within the limit; at the limit the
    integrator holds when integrating would push further into saturation (anti-windup).
    """
    base = kp * e + kd * e_dot
    if has_feedforward:
        base += feedforward
    new = integral + e * dt
    if new > cap:
        new = cap
    elif new < -cap:
        new = -cap
    u = base + ki * new
    held = saturated = False
    if u > limit:
        if e > 0.0:  # integrating would push further into saturation: hold
            new = integral
            held = True
            u = base + ki * new
        if u > limit:
            u = limit
            saturated = True
    elif u < -limit:
        if e < 0.0:
            new = integral
            held = True
            u = base + ki * new
        if u < -limit:
            u = -limit
            saturated = True
    return u, new, held, saturated


# --------------------------------------------------------------------------------------------------------------
# PUMA 560 defaults
# --------------------------------------------------------------------------------------------------------------

#: AKB 1986 Table 7 maximum joint torques, N m (same numbers as puma560.AKB_MAX_JOINT_TORQUE_NM).
PUMA560_TORQUE_LIMIT_NM: tuple[float, ...] = (97.6, 186.4, 89.4, 24.2, 20.1, 21.3)
#: Diagonal inertia used for the design, kg m^2: the largest M_ii over the working poses (motor inertia
#: included), from ``Puma560Dynamics.mass_matrix``.
PUMA560_DESIGN_INERTIA_KG_M2: tuple[float, ...] = (5.0, 7.6, 1.2, 0.205, 0.182, 0.206)
#: Closed-loop bandwidth per joint, rad/s.
PUMA560_DESIGN_BANDWIDTH_RAD_S: tuple[float, ...] = (60.0, 60.0, 60.0, 60.0, 60.0, 60.0)


def pole_placement_gains(inertia: Sequence[float], omega: Sequence[float]
                         ) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """(kp, ki, kd) placing the PID-on-inertia poles at -omega (triple): kp = 3 M w^2, ki = M w^3, kd = 3 M w."""
    kp = tuple(3.0 * m * w * w for m, w in zip(inertia, omega, strict=True))
    ki = tuple(m * w ** 3 for m, w in zip(inertia, omega, strict=True))
    kd = tuple(3.0 * m * w for m, w in zip(inertia, omega, strict=True))
    return kp, ki, kd


_KP, _KI, _KD = pole_placement_gains(PUMA560_DESIGN_INERTIA_KG_M2, PUMA560_DESIGN_BANDWIDTH_RAD_S)


@dataclass(frozen=True)
class Puma560PIDGains:
    """Default PUMA 560 joint PID settings (module docstring). SI units; ``velocity_cutoff_hz`` is the low-pass
    cut-off of the differenced encoder velocity the loop uses."""

    kp: tuple[float, ...] = _KP
    ki: tuple[float, ...] = _KI
    kd: tuple[float, ...] = _KD
    torque_limit_nm: tuple[float, ...] = PUMA560_TORQUE_LIMIT_NM
    gravity_feedforward: bool = True
    velocity_cutoff_hz: float = 50.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "torque_limit_nm"):
            object.__setattr__(self, name, _vec(name, getattr(self, name), 6))
        if not self.velocity_cutoff_hz > 0.0:
            raise ValueError("velocity_cutoff_hz must be > 0")


PUMA560_PID_GAINS = Puma560PIDGains()


def describe_gains(gains: Puma560PIDGains = PUMA560_PID_GAINS) -> str:
    """The gains as a text table (for docs and logs)."""
    rows = ["joint  kp (N m/rad)  ki (N m/(rad s))  kd (N m s/rad)  limit (N m)"]
    for i in range(6):
        rows.append(f"{i + 1:5d}  {gains.kp[i]:12.1f}  {gains.ki[i]:16.1f}  {gains.kd[i]:14.2f}  "
                    f"{gains.torque_limit_nm[i]:11.1f}")
    return "\n".join(rows)


class Puma560JointController:
    """The PUMA workstation's joint controller: ``JointPID`` plus gravity feedforward g(q_desired).

    ``gravity`` is a callable q -> 6 torques (e.g. ``Puma560Dynamics(...).gravity_floats``); it is only called
    when ``gains.gravity_feedforward``. ``update`` has the signature of ``JointPID.update`` without the
    feedforward argument (an extra feedforward, e.g. inertial, can still be passed).
    """

    def __init__(self, dt: float, gravity: Callable[[Sequence[float]], Sequence[float]] | None,
                 gains: Puma560PIDGains = PUMA560_PID_GAINS) -> None:
        if gains.gravity_feedforward and gravity is None:
            raise ValueError("gravity feedforward is on but no gravity function was given")
        self.gains = gains
        self.pid = JointPID(gains.kp, gains.ki, gains.kd, gains.torque_limit_nm, dt)
        self._gravity = gravity if gains.gravity_feedforward else None

    def reset(self) -> None:
        self.pid.reset()

    def update(self, q_desired: Sequence[float], qd_desired: Sequence[float], q_measured: Sequence[float],
               qd_measured: Sequence[float], tau_feedforward: Sequence[float] | None = None) -> tuple[float, ...]:
        ff = tau_feedforward
        if self._gravity is not None:
            g = self._gravity(q_desired)
            ff = g if ff is None else [a + b for a, b in zip(g, ff, strict=True)]
        return self.pid.update(q_desired, qd_desired, q_measured, qd_measured, ff)
