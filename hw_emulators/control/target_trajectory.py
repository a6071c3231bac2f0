"""Desired paths of the target (the marker on the two-link arm) in the table plane, and their joint-space image.

The thesis moves the target in the world X-Y plane with unknown velocities v_px(t), v_py(t) (Section 5.3,
Figs. 5-4, 5-23 ff.) but does not give the two-link's desired trajectories; these are the plausible families
used by the experiment configs. Each path is a frozen dataclass whose ``sample(t)`` returns the world position
``(x, y)`` (m), velocity (m/s) and acceleration (m/s^2) in closed form; the world z of the target is the arm's
plane (the two-link base z, ``hw_emulators.models.two_link``).

- ``StaticPath``: a fixed point (Experiment I, the static object, when carried by the arm).
- ``LinePath``: ``p0 + d A sin(2 pi t / T)``, back and forth along the unit direction d.
- ``CirclePath``: ``c + r (cos(w t + phi), sin(w t + phi))``.
- ``SpiralPath``: a circle whose radius grows as ``r0 + r_rate t``.
- ``RotatingLinePath``: back and forth along a direction that turns at the constant rate w:
  ``p' = R(w t) d v(t)``, ``v(t) = A k cos(k t)``, ``k = 2 pi / T``; ``p(0) = p0``. The position is the exact
  integral (products of sines and cosines, written with a sinc so that ``w = +-k`` needs no special case).

``JointTrajectory`` maps a path to joint references with the arm's inverse kinematics:
``q_d = IK(p)``, ``qd_d = J^-1 v``, ``qdd_d = J^-1 (a - J_dot qd_d)``. The arm starts at rest at the path's
start point ``p(0)``; the path is ramped in by a smooth *time-scaling* ``p_ramped(t) = p(sigma(t))`` with
``sigma' = 10 u^3 - 15 u^4 + 6 u^5``, ``u = t / T_ramp`` (quintic smoothstep on the path speed), so that
``sigma(0) = sigma'(0) = sigma''(0) = 0`` and at ``T_ramp`` ``sigma' = 1, sigma'' = sigma''' = 0``:
position, velocity, acceleration and jerk are continuous, and after the ramp the reference is the path itself,
delayed by ``T_ramp / 2`` (``sigma(t) = t - T_ramp / 2``). Ruckig is not used: it plans towards a fixed target
state, whereas joining a *moving* path exactly needs a re-plan towards the path's state at a join time that itself
depends on the plan; the time-scaling joins exactly, is a closed form of t (deterministic, no state), and costs
one polynomial per sample.

Pure module, plain floats. The paths and the joint references are compiled kernels (one
``JointTrajectory.sample`` is one call); each path's ``kernel_params`` are its kernel's form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hw_emulators.models.compiled import kernel
from hw_emulators.models.two_link import (
    DEFAULT_PARAMETERS,
    TwoLinkParameters,
    _ik_kernel,
    _jacobian_derivative_kernel,
    _jacobian_kernel,
    inverse_kinematics,
    unreachable_message,
    workspace_centre,
)

Vec2 = tuple[float, float]
PathSample = tuple[Vec2, Vec2, Vec2]

_DEFAULT_CENTRE = workspace_centre(DEFAULT_PARAMETERS)


def _point(name: str, value: object) -> Vec2:
    try:
        a, b = value  # type: ignore[misc]
        return float(a), float(b)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a point (x, y) in metres, got {value!r}") from None


@kernel
def _sinc(x):
    """sin(x) / x with sinc(0) = 1 (Taylor series near 0, exact to double precision)."""
    if abs(x) < 1e-4:
        return 1.0 - x * x / 6.0
    return math.sin(x) / x


# -- the paths in closed form, as kernels: (x, y, vx, vy, ax, ay) at t from the path's parameters p ----------
STATIC, LINE, SPIRAL, ROTATING_LINE = 0, 1, 2, 3


@kernel
def _line_kernel(p, t):
    x0, y0, direction, a, period = p[0], p[1], p[2], p[3], p[4]
    k = 2.0 * math.pi / period
    dx, dy = math.cos(direction), math.sin(direction)
    s, c = math.sin(k * t), math.cos(k * t)
    return (x0 + dx * a * s, y0 + dy * a * s, dx * a * k * c, dy * a * k * c, -dx * a * k * k * s,
            -dy * a * k * k * s)


@kernel
def _spiral_kernel(p, t):
    """c + r(t) u(t) with r = r0 + rr t, u = (cos(w t + phase), sin(w t + phase)); rr = 0 is the circle."""
    x0, y0, r0, rr, w, phase = p[0], p[1], p[2], p[3], p[4], p[5]
    r = r0 + rr * t
    th = w * t + phase
    c, s = math.cos(th), math.sin(th)
    # v = r' u + r w u_perp; a = (r'' - r w^2) u + (2 r' w + r w') u_perp, with r'' = w' = 0.
    return (x0 + r * c, y0 + r * s, rr * c - r * w * s, rr * s + r * w * c, -r * w * w * c - 2.0 * rr * w * s,
            -r * w * w * s + 2.0 * rr * w * c)


@kernel
def _rotating_line_kernel(p, t):
    x0, y0, th0, a, period, w = p[0], p[1], p[2], p[3], p[4], p[5]
    k = 2.0 * math.pi / period
    px, py = 0.0, 0.0
    for rate in (w - k, w + k):
        half = 0.5 * rate * t
        g = t * _sinc(half)
        px += g * math.cos(half + th0)
        py += g * math.sin(half + th0)
    gain = 0.5 * a * k
    th = w * t + th0
    ux, uy = math.cos(th), math.sin(th)
    speed = a * k * math.cos(k * t)  # v(t)
    dspeed = -a * k * k * math.sin(k * t)  # v'(t)
    return (x0 + gain * px, y0 + gain * py, speed * ux, speed * uy, dspeed * ux - speed * w * uy,
            dspeed * uy + speed * w * ux)


@kernel
def _path_kernel(kind, p, t):
    if kind == LINE:
        return _line_kernel(p, t)
    if kind == SPIRAL:
        return _spiral_kernel(p, t)
    if kind == ROTATING_LINE:
        return _rotating_line_kernel(p, t)
    return p[0], p[1], 0.0, 0.0, 0.0, 0.0


def _sample(kind: int, p: tuple[float, ...], shift_s: float, t: float) -> PathSample:
    x, y, vx, vy, ax, ay = _path_kernel(kind, p, float(t) - shift_s)
    return (x, y), (vx, vy), (ax, ay)


@dataclass(frozen=True)
class StaticPath:
    """The target held still at ``position_m`` (world x, y)."""

    position_m: Vec2 = _DEFAULT_CENTRE

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_m", _point("position_m", self.position_m))
        object.__setattr__(self, "kernel_params", (STATIC, (*self.position_m, 0.0, 0.0, 0.0, 0.0), 0.0))

    def sample(self, t: float) -> PathSample:
        return self.position_m, (0.0, 0.0), (0.0, 0.0)


@dataclass(frozen=True)
class LinePath:
    """``p0 + d A sin(2 pi t / T)``: back and forth along the direction at ``direction_rad`` from world x."""

    origin_m: Vec2 = _DEFAULT_CENTRE
    direction_rad: float = math.pi / 2.0
    amplitude_m: float = 0.1
    period_s: float = 8.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin_m", _point("origin_m", self.origin_m))
        if not self.period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {self.period_s}")
        object.__setattr__(self, "kernel_params", (LINE, (*self.origin_m, float(self.direction_rad),
                                                          float(self.amplitude_m), float(self.period_s), 0.0), 0.0))

    def sample(self, t: float) -> PathSample:
        return _sample(*self.kernel_params, t)


@dataclass(frozen=True)
class CirclePath:
    """``c + r (cos(w t + phi), sin(w t + phi))``; ``angular_rate_rad_s`` may be negative (clockwise)."""

    centre_m: Vec2 = _DEFAULT_CENTRE
    radius_m: float = 0.1
    angular_rate_rad_s: float = 0.75
    phase_rad: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre_m", _point("centre_m", self.centre_m))
        if self.radius_m < 0.0:
            raise ValueError(f"radius_m must be >= 0, got {self.radius_m}")
        params = (*self.centre_m, float(self.radius_m), 0.0, float(self.angular_rate_rad_s), float(self.phase_rad))
        object.__setattr__(self, "kernel_params", (SPIRAL, params, 0.0))

    def sample(self, t: float) -> PathSample:
        return _sample(*self.kernel_params, t)


@dataclass(frozen=True)
class SpiralPath:
    """A circle of radius ``r0 + r_rate t`` about ``centre_m``: ``c + r(t) (cos(w t + phi), sin(w t + phi))``."""

    centre_m: Vec2 = _DEFAULT_CENTRE
    initial_radius_m: float = 0.05
    radius_rate_m_s: float = 0.01
    angular_rate_rad_s: float = 0.75
    phase_rad: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre_m", _point("centre_m", self.centre_m))
        if self.initial_radius_m < 0.0:
            raise ValueError(f"initial_radius_m must be >= 0, got {self.initial_radius_m}")
        params = (*self.centre_m, float(self.initial_radius_m), float(self.radius_rate_m_s),
                  float(self.angular_rate_rad_s), float(self.phase_rad))
        object.__setattr__(self, "kernel_params", (SPIRAL, params, 0.0))

    def sample(self, t: float) -> PathSample:
        return _sample(*self.kernel_params, t)


@dataclass(frozen=True)
class RotatingLinePath:
    """Back and forth along a turning direction: ``p' = R(w t) d A k cos(k t)``, ``k = 2 pi / T``, ``p(0) = p0``.

    With ``rotation_rate_rad_s = 0`` it is ``LinePath``. Exact position (theta0 = ``direction_rad``)::

        p - p0 = A k / 2 * sum over a in (w - k, w + k) of
                 t (cos(a t / 2 + theta0), sin(a t / 2 + theta0)) sinc(a t / 2)

    The mean of the oscillation drifts by an amount of order ``A w / k``; keep ``w`` well below ``k``.
    """

    origin_m: Vec2 = _DEFAULT_CENTRE
    direction_rad: float = 0.0
    amplitude_m: float = 0.1
    period_s: float = 6.0
    rotation_rate_rad_s: float = 0.1

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin_m", _point("origin_m", self.origin_m))
        if not self.period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {self.period_s}")
        object.__setattr__(self, "kernel_params", (ROTATING_LINE, (
            *self.origin_m, float(self.direction_rad), float(self.amplitude_m), float(self.period_s),
            float(self.rotation_rate_rad_s)), 0.0))

    def sample(self, t: float) -> PathSample:
        return _sample(*self.kernel_params, t)


TargetPath = StaticPath | LinePath | CirclePath | SpiralPath | RotatingLinePath


class JointTrajectory:
    """Joint references (q_d, qd_d, qdd_d) of the two-link arm that make its tip follow ``path``.

    ``sample(t)`` is a pure function of t (no state): the time-scaled path (module docstring) through the inverse
    kinematics with the chosen ``elbow``; q1 is kept continuous by taking the 2 pi branch nearest to the start
    configuration (paths that wind around the base axis by more than pi are not supported). Before
    ``start_time_s`` the reference is the path's start point at rest. Raises ValueError when the path leaves the
    reach or comes within ``min_elbow_sine`` of a singular configuration (|sin q2| small).
    """

    def __init__(self, path: TargetPath, params: TwoLinkParameters = DEFAULT_PARAMETERS, elbow: str = "up",
                 ramp_time_s: float = 2.0, start_time_s: float = 0.0, min_elbow_sine: float = 0.05) -> None:
        if ramp_time_s < 0.0:
            raise ValueError(f"ramp_time_s must be >= 0, got {ramp_time_s}")
        self.path = path
        self.params = params
        self.elbow = elbow
        self.ramp_time_s = float(ramp_time_s)
        self.start_time_s = float(start_time_s)
        self.min_elbow_sine = float(min_elbow_sine)
        p0, _, _ = path.sample(0.0)
        self.start_position_m: Vec2 = p0
        self.initial_joint_position: Vec2 = inverse_kinematics(p0[0], p0[1], elbow, params)
        # the compiled sample's arguments but t
        self._constants = (*path.kernel_params, self.start_time_s, self.ramp_time_s, params.arm, elbow == "down",
                           self.initial_joint_position[0], self.min_elbow_sine)
        _joint_reference_kernel(*self._constants, self.start_time_s)  # loads (or compiles) it before any loop

    def time_scaling(self, t: float) -> tuple[float, float, float]:
        """(sigma, sigma', sigma'') of the ramp: the path time as a function of t - start_time_s."""
        return _time_scaling_kernel(float(t), self.start_time_s, self.ramp_time_s)

    def cartesian(self, t: float) -> PathSample:
        """The time-scaled world path at t: ((x, y), (vx, vy), (ax, ay)), m, m/s, m/s^2."""
        x, y, vx, vy, ax, ay = _cartesian_kernel(*self.path.kernel_params, self.start_time_s,  # type: ignore[attr-defined]
                                                 self.ramp_time_s, float(t))
        return (x, y), (vx, vy), (ax, ay)

    def sample(self, t: float) -> tuple[Vec2, Vec2, Vec2]:
        """(q_d, qd_d, qdd_d) at t, rad, rad/s, rad/s^2."""
        q1, q2, qd1, qd2, qdd1, qdd2, x, y, flag = _joint_reference_kernel(
            *self._constants, float(t))
        if flag:
            if flag == _UNREACHABLE:
                raise ValueError(unreachable_message(x, y, self.params))
            raise ValueError(f"path point ({x:.4f}, {y:.4f}) m is too near a singular configuration (q2 = {q2:.4f})")
        return (q1, q2), (qd1, qd2), (qdd1, qdd2)


@kernel
def _time_scaling_kernel(t, start, T):
    tau = t - start
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= T:
        return tau - 0.5 * T, 1.0, 0.0
    u = tau / T
    u2 = u * u
    u3 = u2 * u
    sigma = T * u3 * u * (2.5 - 3.0 * u + u2)
    sigma_d = u3 * (10.0 - 15.0 * u + 6.0 * u2)
    sigma_dd = 30.0 * u2 * (1.0 - u) * (1.0 - u) / T
    return sigma, sigma_d, sigma_dd


@kernel
def _cartesian_kernel(kind, p, shift, start, T, t):
    sigma, sd, sdd = _time_scaling_kernel(t, start, T)
    x, y, vx, vy, ax, ay = _path_kernel(kind, p, sigma - shift)
    sd2 = sd * sd
    return x, y, vx * sd, vy * sd, ax * sd2 + vx * sdd, ay * sd2 + vy * sdd


_UNREACHABLE, _SINGULAR = 1, 2


@kernel
def _joint_reference_kernel(kind, p, shift, start, T, arm, down, q1_start, min_elbow_sine, t):
    """(q1, q2, qd1, qd2, qdd1, qdd2, x, y, flag) of ``JointTrajectory.sample``; flag 1: (x, y) out of reach,
    2: too near a singular configuration (the caller raises)."""
    x, y, vx, vy, ax, ay = _cartesian_kernel(kind, p, shift, start, T, t)
    q1, q2, reachable = _ik_kernel(x, y, arm, down)
    if not reachable:
        return q1, q2, 0.0, 0.0, 0.0, 0.0, x, y, _UNREACHABLE
    q1 += 2.0 * math.pi * round((q1_start - q1) / (2.0 * math.pi))
    if abs(math.sin(q2)) < min_elbow_sine:
        return q1, q2, 0.0, 0.0, 0.0, 0.0, x, y, _SINGULAR
    j11, j12, j21, j22 = _jacobian_kernel(q1, q2, arm)
    det = j11 * j22 - j12 * j21
    qd1 = (j22 * vx - j12 * vy) / det
    qd2 = (j11 * vy - j21 * vx) / det
    k11, k12, k21, k22 = _jacobian_derivative_kernel(q1, q2, qd1, qd2, arm)
    bx = ax - (k11 * qd1 + k12 * qd2)
    by = ay - (k21 * qd1 + k22 * qd2)
    return q1, q2, qd1, qd2, (j22 * bx - j12 * by) / det, (j11 * by - j21 * bx) / det, x, y, 0
