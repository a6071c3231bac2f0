"""Perspective dynamics of a point seen by a moving camera (Jang 2012, Sections 2.1-2.2, Eqs. 2-5 to 2-13).

State ``x = [X/Z, Y/Z, 1/Z]`` of a point at ``r = [X, Y, Z]`` in the camera frame C (Eq. 2-8); output
``y = [x1, x2]`` (normalised image coordinates). The camera moves with linear velocity ``v_c`` and angular
velocity ``omega`` relative to the world frame F, both expressed in C (Eqs. 2-3, 2-5); the point moves with
``v_p`` relative to F, expressed in C (Eq. 2-2).

The six-vector ``u = [v_cx, v_cy, v_cz, omega_x, omega_y, omega_z]`` is the measurable input of Eq. 3-1.
Units: metres, seconds, radians. Pure functions on numpy arrays; no I/O.

``model_derivative``, ``fill_jacobians`` and ``model_jacobians`` are the same model as the filters use it: a 3-state
x, or a 6-state [x, v_p] with the target's velocity appended (Eq. 2-12 with the terms of Eq. 3-22), and its
Jacobians with respect to the state and to the twist, written in place on plain floats for the per-frame path.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def _split(u: ArrayLike) -> tuple[Array, Array]:
    u = np.asarray(u, dtype=float)
    if u.shape[-1] != 6:
        raise ValueError(f"camera velocity u must have 6 entries [v_c, omega], got shape {u.shape}")
    return u[..., :3], u[..., 3:]


def relative_velocity(r: ArrayLike, u: ArrayLike, v_p: ArrayLike = (0.0, 0.0, 0.0)) -> Array:
    """d/dt of r = [X, Y, Z] in C, Eq. 2-6: ``r' = v_p - v_c - omega x r``."""
    r = np.asarray(r, dtype=float)
    v_c, omega = _split(u)
    return np.asarray(v_p, dtype=float) - v_c - np.cross(omega, r)


def state_from_position(r: ArrayLike) -> Array:
    """x = [X/Z, Y/Z, 1/Z] from r = [X, Y, Z] (Eq. 2-8). Works on (..., 3) arrays; Z must be positive."""
    r = np.asarray(r, dtype=float)
    z = r[..., 2]
    if np.any(z <= 0.0):
        raise ValueError("depth Z must be positive (point in front of the camera)")
    return np.stack([r[..., 0] / z, r[..., 1] / z, 1.0 / z], axis=-1)


def position_from_state(x: ArrayLike) -> Array:
    """r = [x1/x3, x2/x3, 1/x3] from x = [X/Z, Y/Z, 1/Z] (inverse of Eq. 2-8). x3 must be positive."""
    x = np.asarray(x, dtype=float)
    x3 = x[..., 2]
    if np.any(x3 <= 0.0):
        raise ValueError("x3 = 1/Z must be positive")
    return np.stack([x[..., 0] / x3, x[..., 1] / x3, 1.0 / x3], axis=-1)


def omega_terms(y: ArrayLike, u: ArrayLike) -> Array:
    """g(y, u) = [Omega1, Omega2, 0] of Eqs. 2-12 and 3-1 (rotation-induced image motion, known from y, u)."""
    y = np.asarray(y, dtype=float)
    _, (wx, wy, wz) = _split(u)
    x1, x2 = y[0], y[1]
    return np.array(
        [
            x1 * x2 * wx - wy - x1 * x1 * wy + x2 * wz,
            wx + x2 * x2 * wx - x1 * x2 * wy - x1 * wz,
            0.0,
        ]
    )


def f_terms(x: ArrayLike, u: ArrayLike) -> Array:
    """f(x, u) = [f1, f2, f3] of Eq. 2-12 (the part of the dynamics that depends on the unknown depth)."""
    x = np.asarray(x, dtype=float)
    (vx, vy, vz), (wx, wy, _) = _split(u)
    x1, x2, x3 = x
    return np.array(
        [
            (x1 * vz - vx) * x3,
            (x2 * vz - vy) * x3,
            vz * x3 * x3 + (x2 * wx - x1 * wy) * x3,
        ]
    )


def f_jacobian(x: ArrayLike, u: ArrayLike) -> Array:
    """df/dx (3x3) of f in Eq. 2-12; the nominal A of Chapter 6 is its value at x3 -> 0 plus the omega_z terms."""
    x = np.asarray(x, dtype=float)
    (vx, vy, vz), (wx, wy, _) = _split(u)
    x1, x2, x3 = x
    return np.array(
        [
            [vz * x3, 0.0, x1 * vz - vx],
            [0.0, vz * x3, x2 * vz - vy],
            [-wy * x3, wx * x3, 2.0 * vz * x3 + x2 * wx - x1 * wy],
        ]
    )


def unknown_input(x: ArrayLike, v_p: ArrayLike) -> Array:
    """The object-velocity terms of Eq. 2-12, ``[vpx x3 - x1 vpz x3, vpy x3 - x2 vpz x3, -vpz x3^2]``.

    With v_pz = 0 (Assumption 3.1) this is d(t) of Eq. 3-22, ``[vpx x3, vpy x3, 0]``.
    """
    x = np.asarray(x, dtype=float)
    vpx, vpy, vpz = np.asarray(v_p, dtype=float)
    x1, x2, x3 = x
    return np.array([(vpx - x1 * vpz) * x3, (vpy - x2 * vpz) * x3, -vpz * x3 * x3])


def state_derivative(x: ArrayLike, u: ArrayLike, v_p: ArrayLike = (0.0, 0.0, 0.0)) -> Array:
    """Full x' of Eq. 2-12: ``f(x, u) + g(y, u) + d(x, v_p)``, for a point moving with v_p (in C)."""
    x = np.asarray(x, dtype=float)
    return f_terms(x, u) + omega_terms(x[:2], u) + unknown_input(x, v_p)


def project(K_c: ArrayLike, r: ArrayLike) -> Array:
    """Pixel coordinates [u, v] of camera-frame points r (..., 3) through Kc (Eq. 2-13, no distortion)."""
    K_c = np.asarray(K_c, dtype=float)
    m = np.asarray(r, dtype=float)
    m = m / m[..., 2:3]
    pix = m @ K_c.T
    return pix[..., :2]


def normalise(K_c: ArrayLike, pixels: ArrayLike) -> Array:
    """Normalised coordinates [m1, m2] = first two entries of Kc^-1 [u, v, 1] (inverse of Eq. 2-13)."""
    K_c = np.asarray(K_c, dtype=float)
    pixels = np.asarray(pixels, dtype=float)
    homogeneous = np.concatenate([pixels, np.ones((*pixels.shape[:-1], 1))], axis=-1)
    m = homogeneous @ np.linalg.inv(K_c).T
    return m[..., :2]


def pixel_to_normalised_covariance(sigma_px: float, K_c: ArrayLike) -> Array:
    """R = sigma^2 K^-1 K^-T: covariance of the normalised coordinates for isotropic pixel noise (Eq. 2-13)."""
    Kinv = np.linalg.inv(np.asarray(K_c, dtype=float)[:2, :2])
    return sigma_px**2 * (Kinv @ Kinv.T)


def model_derivative(state: ArrayLike, u: ArrayLike, rotate_target_velocity: bool = False) -> Array:
    """s' of the filter's model (Eq. 2-12 + Eq. 3-22; v_p' = 0 or -omega x v_p) for a 3- or 6-state s."""
    s = np.asarray(state, dtype=float)
    vx, vy, vz, wx, wy, wz = (float(v) for v in np.asarray(u, dtype=float))
    x1, x2, x3 = s[:3]
    vpx, vpy, vpz = s[3:6] if s.size == 6 else (0.0, 0.0, 0.0)
    out = [
        (x1 * vz - vx) * x3 + x1 * x2 * wx - wy - x1 * x1 * wy + x2 * wz + (vpx - x1 * vpz) * x3,
        (x2 * vz - vy) * x3 + wx + x2 * x2 * wx - x1 * x2 * wy - x1 * wz + (vpy - x2 * vpz) * x3,
        vz * x3 * x3 + (x2 * wx - x1 * wy) * x3 - vpz * x3 * x3,
    ]
    if s.size == 6:
        if rotate_target_velocity:
            out += [-(wy * vpz - wz * vpy), -(wz * vpx - wx * vpz), -(wx * vpy - wy * vpx)]
        else:
            out += [0.0, 0.0, 0.0]
    return np.array(out)


def fill_jacobians(F: Array, Gu: Array, s: Sequence[float], u: Sequence[float], rotate: bool) -> None:
    """F = ds'/ds (n x n) and G_u = ds'/du (n x 6) of ``model_derivative`` at (s, u), written in place."""
    n = F.shape[0]
    vx, vy, vz, wx, wy, wz = u[0], u[1], u[2], u[3], u[4], u[5]
    x1, x2, x3 = s[0], s[1], s[2]
    vpx, vpy, vpz = (s[3], s[4], s[5]) if n == 6 else (0.0, 0.0, 0.0)
    F.fill(0.0)
    Gu.fill(0.0)
    F[0, 0] = vz * x3 + x2 * wx - 2.0 * x1 * wy - vpz * x3
    F[0, 1] = x1 * wx + wz
    F[0, 2] = x1 * vz - vx + vpx - x1 * vpz
    F[1, 0] = -x2 * wy - wz
    F[1, 1] = vz * x3 + 2.0 * x2 * wx - x1 * wy - vpz * x3
    F[1, 2] = x2 * vz - vy + vpy - x2 * vpz
    F[2, 0] = -wy * x3
    F[2, 1] = wx * x3
    F[2, 2] = 2.0 * vz * x3 + x2 * wx - x1 * wy - 2.0 * vpz * x3
    # d/du: the interaction matrix in x coordinates
    Gu[0, 0] = -x3
    Gu[0, 2] = x1 * x3
    Gu[0, 3] = x1 * x2
    Gu[0, 4] = -(1.0 + x1 * x1)
    Gu[0, 5] = x2
    Gu[1, 1] = -x3
    Gu[1, 2] = x2 * x3
    Gu[1, 3] = 1.0 + x2 * x2
    Gu[1, 4] = -x1 * x2
    Gu[1, 5] = -x1
    Gu[2, 2] = x3 * x3
    Gu[2, 3] = x2 * x3
    Gu[2, 4] = -x1 * x3
    if n == 6:
        F[0, 3] = x3
        F[0, 5] = -x1 * x3
        F[1, 4] = x3
        F[1, 5] = -x2 * x3
        F[2, 5] = -x3 * x3
        if rotate:
            # v_p' = -omega x v_p = v_p x omega: d/dv_p = -[omega]x, d/domega = [v_p]x
            F[3, 4], F[3, 5] = wz, -wy
            F[4, 3], F[4, 5] = -wz, wx
            F[5, 3], F[5, 4] = wy, -wx
            Gu[3, 4], Gu[3, 5] = -vpz, vpy
            Gu[4, 3], Gu[4, 5] = vpz, -vpx
            Gu[5, 3], Gu[5, 4] = -vpy, vpx


def model_jacobians(state: ArrayLike, u: ArrayLike, rotate_target_velocity: bool = False) -> tuple[Array, Array]:
    """(F, G_u): the Jacobians of ``model_derivative`` with respect to the state and to the twist u."""
    s = [float(v) for v in np.asarray(state, dtype=float)]
    F = np.zeros((len(s), len(s)))
    Gu = np.zeros((len(s), 6))
    fill_jacobians(F, Gu, s, [float(v) for v in np.asarray(u, dtype=float)], rotate_target_velocity)
    return F, Gu
