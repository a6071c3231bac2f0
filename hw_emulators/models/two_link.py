"""Two-link direct-drive planar robot that carries the target (Jang 2012, Sections 5.1 and 5.3).

Datasheet
=========
The robot of the thesis's lab is a two-link, revolute, direct-drive arm (no gears) moving in a horizontal plane,
controlled at 1 kHz by a RISE controller under Qmotor (Section 5.1, the thesis's reference [23]). The target (the
fiduciary marker of Figs. 5-4) sits at the tip of link 2.

Dynamic model (Patre, MacKunis, Makkar and Dixon, "Asymptotic tracking for systems with structured and
unstructured uncertainties", IEEE Trans. Control Syst. Technol. 16(2), 2008, the thesis's reference [23]; the
parameter values are those of the same group's public code for this "IMI" arm; the tests hold them against
``tests/data/published_robot_parameters.toml``, section ``[two_link]``)::

    M(q) qdd + Vm(q, qd) qd + Fd qd + Fs tanh(k qd) = tau

    M(q)      = [[p1 + 2 p3 c2, p2 + p3 c2],
                 [p2 + p3 c2,   p2       ]]
    Vm(q, qd) = [[-p3 s2 qd2, -p3 s2 (qd1 + qd2)],
                 [ p3 s2 qd1,  0                ]]
    Fd = diag(fd1, fd2),  Fs = diag(fs1, fs2),  c2 = cos q2, s2 = sin q2

Horizontal plane, so there is no gravity torque. ``M_dot - 2 Vm`` is skew-symmetric (tested).

=================  =========  ==============  =========================================================
parameter          default    unit            source
=================  =========  ==============  =========================================================
p1                 3.473      kg m^2          Patre et al. 2008 / robot_parameters.toml
p2                 0.196      kg m^2          same
p3                 0.242      kg m^2          same
fd                 5.3, 1.1   N m s / rad     viscous friction, same
fs                 8.45, 2.35 N m             static friction amplitude, same
static_friction_   1.0        s / rad         ``tanh(qd)`` of the published model, i.e. k = 1; a larger k
slope (k)                                     gives a sharper, Coulomb-like friction (stiffer ODE)
link_lengths_m     0.40, 0.35 m               NOT part of the published model: chosen here (see below)
base_position_m    0, 0, 0    m               two-link base in the world frame F (PUMA base); set by the
                                              scene config
base_yaw_rad       0.0        rad             rotation of the base frame T about the world z axis
nominal_reach_m    0.45       m               distance from the base of the nominal centre of the target
                                              paths (``workspace_centre``)
=================  =========  ==============  =========================================================

Joint torque limits are a controller setting (``hw_emulators.control.rise``), not part of this model.

Link lengths. They are not in the dynamic model and not in the thesis. With l1 = 0.40 m and l2 = 0.35 m the reach
is 0.05-0.75 m; a path of +-0.2 m in *any* direction around the nominal centre 0.45 m from the base keeps the tip
between 0.25 m and 0.65 m, i.e. the elbow angle between about 60 deg and 142 deg, well away from the singular
stretched (0 deg) and folded (180 deg) configurations. They are also consistent with the inertial parameters:
p3 = m2 l1 lc2 = 0.242 gives m2 lc2 = 0.605 kg m, and p2 = m2 lc2^2 + I2 = 0.196 then needs lc2 < 0.33 m < l2.

Kinematics. q1 is the angle of link 1 from the base x axis, q2 the angle of link 2 relative to link 1 (both
counter-clockwise seen from above, +z up). The end effector (the target marker) in the base frame T is
``(l1 c1 + l2 c12, l1 s1 + l2 s12)``; in the world it is rotated by ``base_yaw_rad`` and shifted by
``base_position_m``; its world z is the base z (the arm moves in the horizontal plane z = base z).
Elbow convention of ``inverse_kinematics``: ``elbow="up"`` gives q2 in [0, pi], ``"down"`` q2 in [-pi, 0].

Everything here is plain Python floats on tuples: a numpy call on a 2-vector costs more than the arithmetic it
does. Pure module: no I/O, no clock, no threads.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from hw_emulators.models.compiled import kernel

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Mat2 = tuple[tuple[float, float], tuple[float, float]]


def _pair(name: str, value: object) -> Vec2:
    try:
        a, b = value  # type: ignore[misc]
        return float(a), float(b)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair of numbers, got {value!r}") from None


@dataclass(frozen=True)
class TwoLinkParameters:
    """Parameters of the two-link direct-drive arm; see the module docstring for units and sources."""

    p1: float = 3.473
    p2: float = 0.196
    p3: float = 0.242
    fd: Vec2 = (5.3, 1.1)
    fs: Vec2 = (8.45, 2.35)
    link_lengths_m: Vec2 = (0.40, 0.35)
    base_position_m: Vec3 = (0.0, 0.0, 0.0)
    base_yaw_rad: float = 0.0
    static_friction_slope: float = 1.0
    nominal_reach_m: float = 0.45

    def __post_init__(self) -> None:
        object.__setattr__(self, "fd", _pair("fd", self.fd))
        object.__setattr__(self, "fs", _pair("fs", self.fs))
        object.__setattr__(self, "link_lengths_m", _pair("link_lengths_m", self.link_lengths_m))
        try:
            bx, by, bz = self.base_position_m
        except (TypeError, ValueError):
            raise ValueError(f"base_position_m must be (x, y, z), got {self.base_position_m!r}") from None
        object.__setattr__(self, "base_position_m", (float(bx), float(by), float(bz)))
        if not (self.p1 > 0.0 and self.p2 > 0.0 and self.p3 >= 0.0):
            raise ValueError(f"p1, p2 must be > 0 and p3 >= 0 (kg m^2), got {self.p1}, {self.p2}, {self.p3}")
        # det M = p1 p2 - p2^2 - p3^2 c2^2 must stay positive for every q2.
        if self.p1 * self.p2 - self.p2 * self.p2 - self.p3 * self.p3 <= 0.0:
            raise ValueError("p1 p2 - p2^2 - p3^2 must be > 0, else M(q) is singular for some q2")
        if min(self.fd) < 0.0 or min(self.fs) < 0.0 or self.static_friction_slope < 0.0:
            raise ValueError("friction coefficients fd, fs and static_friction_slope must be >= 0")
        l1, l2 = self.link_lengths_m
        if l1 <= 0.0 or l2 <= 0.0:
            raise ValueError(f"link lengths must be > 0 m, got {self.link_lengths_m}")
        if not abs(l1 - l2) < self.nominal_reach_m < l1 + l2:
            raise ValueError(f"nominal_reach_m must lie inside the reach ({abs(l1 - l2)}, {l1 + l2}) m")
        bx, by, bz = self.base_position_m
        # the kinematics kernels' constants (not a field: equality, hashing and repr use the fields)
        object.__setattr__(self, "arm", (l1, l2, bx, by, bz, float(self.base_yaw_rad)))

    @property
    def reach_m(self) -> Vec2:
        """(minimum, maximum) distance of the tip from the base axis, m."""
        l1, l2 = self.link_lengths_m
        return abs(l1 - l2), l1 + l2


DEFAULT_PARAMETERS = TwoLinkParameters()


# ----------------------------------------------------------------------------------------------- dynamics
def mass_matrix(q: Vec2, params: TwoLinkParameters = DEFAULT_PARAMETERS) -> Mat2:
    """Inertia matrix M(q), kg m^2 (symmetric positive definite)."""
    c2 = math.cos(q[1])
    m12 = params.p2 + params.p3 * c2
    return ((params.p1 + 2.0 * params.p3 * c2, m12), (m12, params.p2))


def coriolis_matrix(q: Vec2, qd: Vec2, params: TwoLinkParameters = DEFAULT_PARAMETERS) -> Mat2:
    """Centripetal-Coriolis matrix Vm(q, qd), kg m^2 / s, such that M_dot - 2 Vm is skew-symmetric."""
    h = params.p3 * math.sin(q[1])
    return ((-h * qd[1], -h * (qd[0] + qd[1])), (h * qd[0], 0.0))


def friction(qd: Vec2, params: TwoLinkParameters = DEFAULT_PARAMETERS) -> Vec2:
    """Friction torque Fd qd + Fs tanh(k qd), N m (opposes motion when moved to the torque side)."""
    k = params.static_friction_slope
    return (params.fd[0] * qd[0] + params.fs[0] * math.tanh(k * qd[0]),
            params.fd[1] * qd[1] + params.fs[1] * math.tanh(k * qd[1]))


def _bias_torque(q2: float, qd1: float, qd2: float, params: TwoLinkParameters) -> Vec2:
    """Vm(q, qd) qd + friction(qd), N m."""
    h = params.p3 * math.sin(q2)
    k = params.static_friction_slope
    b1 = -h * (2.0 * qd1 * qd2 + qd2 * qd2) + params.fd[0] * qd1 + params.fs[0] * math.tanh(k * qd1)
    b2 = h * qd1 * qd1 + params.fd[1] * qd2 + params.fs[1] * math.tanh(k * qd2)
    return b1, b2


def forward_dynamics(q: Vec2, qd: Vec2, tau: Vec2, params: TwoLinkParameters = DEFAULT_PARAMETERS) -> Vec2:
    """Joint accelerations qdd = M^-1 (tau - Vm qd - Fd qd - Fs tanh(k qd)), rad/s^2."""
    (m11, m12), (_, m22) = mass_matrix(q, params)
    b1, b2 = _bias_torque(q[1], qd[0], qd[1], params)
    r1, r2 = tau[0] - b1, tau[1] - b2
    det = m11 * m22 - m12 * m12
    return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


def inverse_dynamics(q: Vec2, qd: Vec2, qdd: Vec2, params: TwoLinkParameters = DEFAULT_PARAMETERS) -> Vec2:
    """Joint torques tau = M qdd + Vm qd + Fd qd + Fs tanh(k qd), N m."""
    (m11, m12), (_, m22) = mass_matrix(q, params)
    b1, b2 = _bias_torque(q[1], qd[0], qd[1], params)
    return m11 * qdd[0] + m12 * qdd[1] + b1, m12 * qdd[0] + m22 * qdd[1] + b2


def kinetic_energy(q: Vec2, qd: Vec2, params: TwoLinkParameters = DEFAULT_PARAMETERS) -> float:
    """0.5 qd^T M(q) qd, J."""
    (m11, m12), (_, m22) = mass_matrix(q, params)
    return 0.5 * (m11 * qd[0] * qd[0] + 2.0 * m12 * qd[0] * qd[1] + m22 * qd[1] * qd[1])


# --------------------------------------------------------------------------------------------- kinematics
# Kernels on floats with the arm's constants ``arm = (l1, l2, bx, by, bz, base_yaw)`` (``TwoLinkParameters.arm``);
# the functions below are their public, tuple-level form.
@kernel
def tip_kernel(q1, q2, arm):
    l1, l2, bx, by, bz, yaw = arm[0], arm[1], arm[2], arm[3], arm[4], arm[5]
    a1 = q1 + yaw
    a12 = a1 + q2
    return bx + l1 * math.cos(a1) + l2 * math.cos(a12), by + l1 * math.sin(a1) + l2 * math.sin(a12), bz


@kernel
def _jacobian_kernel(q1, q2, arm):
    l1, l2, yaw = arm[0], arm[1], arm[5]
    a1 = q1 + yaw
    a12 = a1 + q2
    c1, s1, c12, s12 = math.cos(a1), math.sin(a1), math.cos(a12), math.sin(a12)
    return -l1 * s1 - l2 * s12, -l2 * s12, l1 * c1 + l2 * c12, l2 * c12


@kernel
def _jacobian_derivative_kernel(q1, q2, w1, qd2, arm):
    l1, l2, yaw = arm[0], arm[1], arm[5]
    a1 = q1 + yaw
    a12 = a1 + q2
    w12 = w1 + qd2
    c1, s1, c12, s12 = math.cos(a1), math.sin(a1), math.cos(a12), math.sin(a12)
    return -l1 * c1 * w1 - l2 * c12 * w12, -l2 * c12 * w12, -l1 * s1 * w1 - l2 * s12 * w12, -l2 * s12 * w12


@kernel
def _ik_kernel(x, y, arm, down):
    """(q1, q2, reachable); ``down``: elbow down. Out of reach: cos q2 from the law of cosines is outside [-1, 1]
    by more than a tolerance of 1e-12 m (on the boundary the two solutions coincide, and c2 is clamped)."""
    l1, l2, bx, by, yaw = arm[0], arm[1], arm[2], arm[3], arm[5]
    cy, sy = math.cos(yaw), math.sin(yaw)
    dx, dy = x - bx, y - by
    xb, yb = cy * dx + sy * dy, -sy * dx + cy * dy  # into the base frame T
    r2 = xb * xb + yb * yb
    c2 = (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    reachable = True
    if abs(c2) > 1.0:
        reachable = abs(c2) - 1.0 <= 1e-12 / min(l1, l2)
        c2 = 1.0 if c2 > 0.0 else -1.0
    s2 = math.sqrt(max(0.0, 1.0 - c2 * c2))
    if down:
        s2 = -s2
    q2 = math.atan2(s2, c2)
    q1 = math.atan2(yb, xb) - math.atan2(l2 * s2, l1 + l2 * c2)
    q1 = math.atan2(math.sin(q1), math.cos(q1))
    return q1, q2, reachable


def end_effector_position(q: Vec2, params: TwoLinkParameters = DEFAULT_PARAMETERS) -> Vec3:
    """World position (x, y, z) of the tip of link 2 (the target marker), m."""
    return tip_kernel(float(q[0]), float(q[1]), params.arm)  # type: ignore[attr-defined]


def jacobian(q: Vec2, params: TwoLinkParameters = DEFAULT_PARAMETERS) -> Mat2:
    """Planar Jacobian d(x, y)/dq of the tip in world axes, m/rad (the z row is zero)."""
    j11, j12, j21, j22 = _jacobian_kernel(float(q[0]), float(q[1]), params.arm)  # type: ignore[attr-defined]
    return (j11, j12), (j21, j22)


def jacobian_derivative(q: Vec2, qd: Vec2, params: TwoLinkParameters = DEFAULT_PARAMETERS) -> Mat2:
    """Time derivative J_dot(q, qd) of ``jacobian``, m/(rad s)."""
    k11, k12, k21, k22 = _jacobian_derivative_kernel(float(q[0]), float(q[1]), float(qd[0]), float(qd[1]),
                                                     params.arm)  # type: ignore[attr-defined]
    return (k11, k12), (k21, k22)


def end_effector_velocity(q: Vec2, qd: Vec2, params: TwoLinkParameters = DEFAULT_PARAMETERS) -> Vec3:
    """World velocity (vx, vy, vz) of the tip, m/s (vz = 0: the arm moves in a horizontal plane)."""
    (j11, j12), (j21, j22) = jacobian(q, params)
    return j11 * qd[0] + j12 * qd[1], j21 * qd[0] + j22 * qd[1], 0.0


def unreachable_message(x: float, y: float, params: TwoLinkParameters) -> str:
    l1, l2 = params.link_lengths_m
    bx, by, _ = params.base_position_m
    r = math.hypot(x - bx, y - by)
    return (f"target ({x:.4f}, {y:.4f}) m is unreachable: {r:.4f} m from the base axis, reach is "
            f"[{abs(l1 - l2):.4f}, {l1 + l2:.4f}] m (link lengths {l1}, {l2} m)")


def inverse_kinematics(x: float, y: float, elbow: str = "up", params: TwoLinkParameters = DEFAULT_PARAMETERS) -> Vec2:
    """Joint angles (q1, q2) that put the tip at world (x, y); q1 in (-pi, pi].

    ``elbow="up"`` returns q2 in [0, pi], ``"down"`` q2 in [-pi, 0]. Raises ValueError when (x, y) is outside the
    annulus of reach ``|l1 - l2| <= r <= l1 + l2`` around the base axis (a tolerance of 1e-12 m is accepted on the
    boundary, where the two solutions coincide).
    """
    if elbow not in ("up", "down"):
        raise ValueError(f"elbow must be 'up' or 'down', got {elbow!r}")
    q1, q2, reachable = _ik_kernel(float(x), float(y), params.arm, elbow == "down")  # type: ignore[attr-defined]
    if not reachable:
        raise ValueError(unreachable_message(x, y, params))
    return q1, q2


def workspace_centre(params: TwoLinkParameters = DEFAULT_PARAMETERS) -> tuple[float, float]:
    """World (x, y) of the nominal centre of the target paths: ``nominal_reach_m`` along the base x axis, m."""
    bx, by, _ = params.base_position_m
    r = params.nominal_reach_m
    return bx + r * math.cos(params.base_yaw_rad), by + r * math.sin(params.base_yaw_rad)


# ---------------------------------------------------------------------------------------------- the plant
@kernel
def _acceleration_kernel(p, q2, w1, w2, tau1, tau2):
    """qdd = M(q)^-1 (tau - Vm(q, qd) qd - Fd qd - Fs tanh(k qd)) in floats; p = (p1, p2, p3, fd1, fd2, fs1, fs2,
    k)."""
    p1, p2, p3, fd1, fd2, fs1, fs2, k = p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]
    c2 = math.cos(q2)
    h = p3 * math.sin(q2)
    m11 = p1 + 2.0 * p3 * c2
    m12 = p2 + p3 * c2
    r1 = tau1 + h * (2.0 * w1 * w2 + w2 * w2) - fd1 * w1 - fs1 * math.tanh(k * w1)
    r2 = tau2 - h * w1 * w1 - fd2 * w2 - fs2 * math.tanh(k * w2)
    det = m11 * p2 - m12 * m12
    return (p2 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


@kernel
def rk4_kernel(p, q1, q2, w1, w2, tau1, tau2, h, substeps):
    """``substeps`` classical RK4 steps of h with tau held: (q1, q2, qd1, qd2) after them and the acceleration
    at the start."""
    hh = 0.5 * h
    a0 = b0 = 0.0
    for i in range(substeps):
        a1, b1 = _acceleration_kernel(p, q2, w1, w2, tau1, tau2)
        if i == 0:
            a0, b0 = a1, b1
        w1b, w2b = w1 + hh * a1, w2 + hh * b1
        a2, b2 = _acceleration_kernel(p, q2 + hh * w2, w1b, w2b, tau1, tau2)
        w1c, w2c = w1 + hh * a2, w2 + hh * b2
        a3, b3 = _acceleration_kernel(p, q2 + hh * w2b, w1c, w2c, tau1, tau2)
        w1d, w2d = w1 + h * a3, w2 + h * b3
        a4, b4 = _acceleration_kernel(p, q2 + h * w2c, w1d, w2d, tau1, tau2)
        q1 += h / 6.0 * (w1 + 2.0 * (w1b + w1c) + w1d)
        q2 += h / 6.0 * (w2 + 2.0 * (w2b + w2c) + w2d)
        w1 += h / 6.0 * (a1 + 2.0 * (a2 + a3) + a4)
        w2 += h / 6.0 * (b1 + 2.0 * (b2 + b3) + b4)
    return q1, q2, w1, w2, a0, b0


class TwoLinkPlant:
    """The arm as a 1 kHz step object: torque held over the tick (zero-order hold), classic RK4 integration.

    ``step(tau)`` advances ``dt`` seconds in ``substeps`` RK4 steps (default 1: the model is not stiff at 1 ms with
    the published friction; with ``static_friction_slope`` above about 100 s/rad use more substeps). Attributes
    ``q``, ``qd`` (tuples, rad and rad/s), ``qdd`` (last acceleration at the start of the tick), ``t`` (s),
    ``ticks``, ``last_step_ns`` (self-timing). Measured: kinetic energy drift without torque or friction
    about 1e-13 relative over 10 s at 1 ms (``tests/hw_emulators/test_two_link.py``); one step, a compiled kernel
    (``rk4_kernel``; ``benchmarks/bench_two_link.py`` times it).
    """

    def __init__(self, params: TwoLinkParameters = DEFAULT_PARAMETERS, dt: float = 1e-3, q0: Vec2 = (0.0, 0.0),
                 qd0: Vec2 = (0.0, 0.0), substeps: int = 1) -> None:
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0 s, got {dt}")
        if int(substeps) < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        self.params = params
        self.dt = float(dt)
        self.substeps = int(substeps)
        self._h = self.dt / self.substeps
        # the parameters of the compiled step (floats: one compiled signature)
        self._p = tuple(float(v) for v in (params.p1, params.p2, params.p3, params.fd[0], params.fd[1],
                                           params.fs[0], params.fs[1], params.static_friction_slope))
        rk4_kernel(self._p, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self._h, 1)  # load (or compile) it before any loop
        self.reset(q0, qd0)

    def reset(self, q0: Vec2 = (0.0, 0.0), qd0: Vec2 = (0.0, 0.0), t0: float = 0.0) -> None:
        self.q: Vec2 = _pair("q0", q0)
        self.qd: Vec2 = _pair("qd0", qd0)
        self.qdd: Vec2 = (0.0, 0.0)
        self.t0 = float(t0)
        self.t = self.t0
        self.ticks = 0
        self.last_step_ns = 0

    def step(self, tau: Vec2) -> Vec2:
        """Advance one tick with the torque ``tau`` (N m) held; returns the new ``q``."""
        start = time.perf_counter_ns()
        (q1, q2), (w1, w2) = self.q, self.qd
        self.absorb(rk4_kernel(self._p, q1, q2, w1, w2, float(tau[0]), float(tau[1]), self._h, self.substeps),
                    start)
        return self.q

    @property
    def constants(self) -> tuple:
        """``rk4_kernel``'s constants: (parameters, step h, substeps)."""
        return self._p, self._h, self.substeps

    def absorb(self, state: tuple[float, ...], start_ns: int) -> None:
        """Take one tick's ``rk4_kernel`` result (q1, q2, qd1, qd2, qdd1, qdd2), computed here or in a fused
        tick, and count it."""
        q1, q2, w1, w2, a1, b1 = state
        self.qdd = (a1, b1)
        self.q = (q1, q2)
        self.qd = (w1, w2)
        self.ticks += 1
        self.t = self.t0 + self.ticks * self.dt
        self.last_step_ns = time.perf_counter_ns() - start_ns

    def end_effector_position(self) -> Vec3:
        """World position of the target marker at the current state, m."""
        return end_effector_position(self.q, self.params)

    def end_effector_velocity(self) -> Vec3:
        """World velocity of the target marker at the current state, m/s."""
        return end_effector_velocity(self.q, self.qd, self.params)
