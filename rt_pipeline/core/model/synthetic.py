"""Closed-form relative motion of a camera and a point, for checking the observer without any hardware.

World frame F (z up, table plane z = 0); camera frame C (z along the optical axis). The camera moves with the
twist u = [v_c, omega] expressed in C (Eq. 2-3); for a constant twist its pose has the closed form

    R(t) = R0 exp(t [omega]x),      c(t) = c0 + R0 J(t) v_c,
    J(t) = int_0^t exp(s [omega]x) ds = t I + (1 - cos th)/w^2 [omega]x + (t - sin th / w)/w^2 [omega]x^2,

with w = |omega|, th = w t (the SE(3) left Jacobian). The point's camera-frame position is
r = R^T (p - c) (Section 5.1), its state x follows from Eq. 2-8, and its velocity in C is R^T p'.

Point motions (the scenarios of Assumption 3.1 / Section 3.5):
- ``StaticPoint``: p' = 0, d = 0.
- ``CameraAxisLine``: p' = R(t) [v_px, 0, 0], a point moving along the camera's x axis (a straight line while
  the camera does not rotate, a circle while it turns about its optical axis): d = v_px x3 exactly (D = e1).
- ``SpiralPoint``: a circle in the table plane whose radius changes at a constant rate, seen by a camera that
  turns only about its optical axis: v_pz = 0 in C, Dd = D1 v_px x3 + D2 v_py x3.
Pure numpy; no I/O and no clock.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rt_pipeline.core.model.perspective import project, state_from_position

Array = NDArray[np.float64]

#: A camera looking straight down: x_c = world x, y_c = -world y, z_c = -world z.
DOWNWARD = np.diag([1.0, -1.0, -1.0])


def skew(w: ArrayLike) -> Array:
    """[w]x, so that skew(w) @ r = w x r."""
    wx, wy, wz = np.asarray(w, dtype=float)
    return np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])


def so3_exp(w: ArrayLike, t: float) -> Array:
    """exp(t [w]x) by Rodrigues' formula."""
    w = np.asarray(w, dtype=float)
    n = float(np.linalg.norm(w))
    W = skew(w)
    if n * abs(t) < 1e-12:
        return np.eye(3) + t * W
    th = n * t
    return np.eye(3) + np.sin(th) / n * W + (1.0 - np.cos(th)) / n**2 * (W @ W)


def so3_left_jacobian_integral(w: ArrayLike, t: float) -> Array:
    """J(t) = int_0^t exp(s [w]x) ds (closed form; Taylor series for small |w| t)."""
    w = np.asarray(w, dtype=float)
    n = float(np.linalg.norm(w))
    W = skew(w)
    th = n * t
    if abs(th) < 1e-4:
        return t * np.eye(3) + t**2 / 2.0 * W + t**3 / 6.0 * (W @ W)
    return t * np.eye(3) + (1.0 - np.cos(th)) / n**2 * W + (t - np.sin(th) / n) / n**2 * (W @ W)


@dataclass(frozen=True)
class ConstantTwistCamera:
    """A camera moving with constant v_c, omega (in its own frame) from the pose (R0, c0)."""

    v_c: tuple[float, float, float]
    omega: tuple[float, float, float]
    R0: Array = field(default_factory=lambda: DOWNWARD.copy())
    c0: tuple[float, float, float] = (0.0, 0.0, 0.8)

    def pose(self, t: float) -> tuple[Array, Array]:
        R0 = np.asarray(self.R0)
        R = R0 @ so3_exp(self.omega, t)
        c = np.asarray(self.c0, dtype=float) + R0 @ so3_left_jacobian_integral(self.omega, t) @ np.asarray(self.v_c)
        return R, c

    def twist(self, t: float) -> Array:
        return np.array([*self.v_c, *self.omega], dtype=float)


class CameraTrajectory(Protocol):
    """What a point motion and the sampler need of a camera: its pose and twist over time."""

    R0: Array

    def pose(self, t: float) -> tuple[Array, Array]: ...

    def twist(self, t: float) -> Array: ...


class PointMotion:
    """A point's world position p(t) and velocity p'(t); subclasses give them in closed form."""

    def position(self, t: float, camera: CameraTrajectory) -> Array:
        raise NotImplementedError

    def velocity(self, t: float, camera: CameraTrajectory) -> Array:
        raise NotImplementedError


@dataclass(frozen=True)
class StaticPoint(PointMotion):
    p0: tuple[float, float, float]

    def position(self, t: float, camera: CameraTrajectory) -> Array:
        return np.asarray(self.p0, dtype=float)

    def velocity(self, t: float, camera: CameraTrajectory) -> Array:
        return np.zeros(3)


@dataclass(frozen=True)
class CameraAxisLine(PointMotion):
    """p' = R(t) [v_px, 0, 0]: constant speed along the camera's x axis (d = v_px x3, D = e1)."""

    p0: tuple[float, float, float]
    v_px: float

    def position(self, t: float, camera: CameraTrajectory) -> Array:
        if not isinstance(camera, ConstantTwistCamera):
            raise TypeError("CameraAxisLine has a closed form only for a constant-twist camera")
        J = so3_left_jacobian_integral(camera.omega, t)
        return np.asarray(self.p0, dtype=float) + np.asarray(camera.R0) @ J @ np.array([self.v_px, 0.0, 0.0])

    def velocity(self, t: float, camera: CameraTrajectory) -> Array:
        R, _ = camera.pose(t)
        return R @ np.array([self.v_px, 0.0, 0.0])


@dataclass(frozen=True)
class SpiralPoint(PointMotion):
    """A circle in the plane z = z0 with radius rho0 + rho_rate t, at angular rate phi_rate (world frame)."""

    center: tuple[float, float, float]
    rho0: float
    rho_rate: float
    phi0: float
    phi_rate: float

    def position(self, t: float, camera: CameraTrajectory) -> Array:
        rho = self.rho0 + self.rho_rate * t
        phi = self.phi0 + self.phi_rate * t
        return np.asarray(self.center, dtype=float) + rho * np.array([np.cos(phi), np.sin(phi), 0.0])

    def velocity(self, t: float, camera: CameraTrajectory) -> Array:
        rho = self.rho0 + self.rho_rate * t
        phi = self.phi0 + self.phi_rate * t
        c, s = np.cos(phi), np.sin(phi)
        return np.array([self.rho_rate * c - rho * self.phi_rate * s, self.rho_rate * s + rho * self.phi_rate * c, 0.0])


@dataclass(frozen=True)
class RelativeMotion:
    """Sampled ground truth: times, camera-frame positions r, states x, point velocities in C, twists u."""

    t: Array
    r: Array
    x: Array
    v_p: Array
    u: Array


def sample(camera: CameraTrajectory, point: PointMotion, times: ArrayLike) -> RelativeMotion:
    """Ground truth at the given times: r = R^T (p - c) (Section 5.1), x (Eq. 2-8), v_p = R^T p'."""
    times = np.asarray(times, dtype=float)
    r = np.empty((times.size, 3))
    v_p = np.empty((times.size, 3))
    u = np.empty((times.size, 6))
    for i, t in enumerate(times):
        R, c = camera.pose(float(t))
        r[i] = R.T @ (point.position(float(t), camera) - c)
        v_p[i] = R.T @ point.velocity(float(t), camera)
        u[i] = camera.twist(float(t))
    return RelativeMotion(times, r, state_from_position(r), v_p, u)


def image_coordinates(truth: RelativeMotion, K_c: ArrayLike) -> Array:
    """Pixels [u, v] of the point through Kc (Eq. 2-13)."""
    return project(K_c, truth.r)


def twist_function(camera: ConstantTwistCamera) -> Callable[[float], tuple[float, ...]]:
    """u(t) for the observer: the camera twist as the PUMA workstation would send it (plain floats)."""
    u = tuple(float(v) for v in (*camera.v_c, *camera.omega))
    return lambda _t: u


class SampledCamera:
    """A camera driven by a time-varying twist u(t) (camera frame), integrated on a fine grid.

    Each grid step applies the exact exponential of the twist at the step's midpoint, so the pose error is
    O(dt^2) per unit time; ``pose(t)`` propagates from the grid point below t with the same rule.
    """

    def __init__(self, twist_fn: Callable[[float], tuple[float, ...]], t_end: float, dt: float = 1e-3,
                 R0: ArrayLike = DOWNWARD, c0: ArrayLike = (0.0, 0.0, 0.8)) -> None:
        self._twist_fn = twist_fn
        self.dt = float(dt)
        n = int(np.ceil(t_end / dt)) + 2
        self._R = np.empty((n, 3, 3))
        self._c = np.empty((n, 3))
        self._R[0] = np.asarray(R0, dtype=float)
        self._c[0] = np.asarray(c0, dtype=float)
        self.R0 = self._R[0].copy()
        for k in range(n - 1):
            self._R[k + 1], self._c[k + 1] = self._advance(self._R[k], self._c[k], k * dt, dt)

    def _advance(self, R: Array, c: Array, t: float, h: float) -> tuple[Array, Array]:
        u = np.asarray(self._twist_fn(t + 0.5 * h), dtype=float)
        v, w = u[:3], u[3:]
        return R @ so3_exp(w, h), c + R @ so3_left_jacobian_integral(w, h) @ v

    def pose(self, t: float) -> tuple[Array, Array]:
        k = min(int(t / self.dt), self._R.shape[0] - 2)
        rest = t - k * self.dt
        if rest <= 1e-15:
            return self._R[k], self._c[k]
        return self._advance(self._R[k], self._c[k], k * self.dt, rest)

    def twist(self, t: float) -> Array:
        return np.asarray(self._twist_fn(t), dtype=float)


@dataclass(frozen=True)
class WorldLine(PointMotion):
    """Back and forth on a straight line in the world: p = p0 + direction * amplitude * sin(2 pi t / period)."""

    p0: tuple[float, float, float]
    direction: tuple[float, float, float]
    amplitude: float
    period: float

    def position(self, t: float, camera: CameraTrajectory) -> Array:
        s = self.amplitude * np.sin(2.0 * np.pi * t / self.period)
        return np.asarray(self.p0, dtype=float) + s * np.asarray(self.direction, dtype=float)

    def velocity(self, t: float, camera: CameraTrajectory) -> Array:
        k = 2.0 * np.pi / self.period
        return self.amplitude * k * np.cos(k * t) * np.asarray(self.direction, dtype=float)


class CameraAxisMotion(PointMotion):
    """A point moving along the camera's x axis with speed v_px(t): p' = R(t) [v_px(t), 0, 0] (d = v_px x3).

    This is Section 3.5's "object moving on a circle observed by a camera in circular motion": in the world
    the path is an arc that turns with the camera. p(t) is integrated on a fine grid (Simpson per step), then
    interpolated linearly (error below 1e-8 m for thesis-sized motion).
    """

    def __init__(self, p0: ArrayLike, speed: Callable[[float], float], camera: CameraTrajectory,
                 t_end: float, dt: float = 1e-3) -> None:
        self._speed = speed
        self._camera = camera
        self.dt = float(dt)
        n = int(np.ceil(t_end / dt)) + 2
        self._p = np.empty((n, 3))
        self._p[0] = np.asarray(p0, dtype=float)
        ex = np.array([1.0, 0.0, 0.0])

        def pdot(t: float) -> Array:
            return camera.pose(t)[0] @ ex * speed(t)

        start = pdot(0.0)
        for k in range(n - 1):  # Simpson's rule per step; a step's end is the next one's start
            end = pdot((k + 1) * dt)
            self._p[k + 1] = self._p[k] + dt / 6.0 * (start + 4.0 * pdot((k + 0.5) * dt) + end)
            start = end

    def position(self, t: float, camera: CameraTrajectory) -> Array:
        k = min(int(t / self.dt), self._p.shape[0] - 2)
        a = t / self.dt - k
        return (1.0 - a) * self._p[k] + a * self._p[k + 1]

    def velocity(self, t: float, camera: CameraTrajectory) -> Array:
        return self._camera.pose(t)[0] @ np.array([self._speed(t), 0.0, 0.0])
