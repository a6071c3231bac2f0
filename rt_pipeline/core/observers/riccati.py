"""The gain policy of the Riccati UIO: the UIO of Eq. 3-5 (``uio.UnknownInputObserver(RiccatiGains(...))``) with a
time-varying gain K(t) from the Riccati equation of its decoupled error system: an observer for a time-varying A
(the thesis's Chapter 6), the optimal gain of the thesis's structure.

Structure. With D = e_j (the unknown input, e.g. the target's velocity, enters image coordinate j only) and
Y = 0, Eq. 3-6 gives E = -D (CD)^+ and M = I - e_j e_j': the observer takes x_hat_j = y_j as measured and
estimates s = [x_i, x3] (i the other image coordinate) from y_i, with the unknown input decoupled (M D = 0) as
in every UIO here. The gains K[i][i] = k_i and K[2][i] = k_3 are the whole design; N(t) = M A - K(t) C and
L(t) = K(t) (I + C E) - M A E follow, so Eq. 3-8 holds at every t and z = x_hat + E y stays continuous when
K changes (E is constant).

The gain (Kalman-Bucy). On s the linearised error obeys s_e' = F_s s_e + w - K (H s_e - n_i), H = [1, 0], with
F_s the rows and columns [i, 3] of the model's Jacobian at (x_hat, u) (``perspective.fill_jacobians``: A(t) from the
measured velocities and the estimate). The noise comes from the sensor model only, as the EKF's does:

    R_c = R_ii T                     pixel noise of channel i (R: ``pixel_to_normalised_covariance``, T: frame)
    Q   = G_s S_u G_s' + b b' R_jj T  the twist's noise through d s'/d u (S_u: spectral density), and the
                                      measured y_j used in place of x_j (b: column j of the Jacobian, rows [i, 3])

    P' = F_s P + P F_s' + Q - P H' H P / R_c,    K_s = P H' / R_c = [p11, p12] / R_c               (R1)

P starts at diag(R_ii, sigma_x3^2) (the EKF's initial depth uncertainty) and is advanced over each frame interval
(F_s and Q held at the interval's start) in substeps that split prediction and measurement (``_propagate``); the
gain taken at a frame is used until the next.
The gain falls as P shrinks, as a Kalman filter's does, and follows |v_i - x_i v_z|, the velocity that carries the
depth, whatever it does over the run.

Guarantee: that of the Kalman-Bucy filter for the linearisation along the estimate (exponential stability
when the pair (F_s, H) is uniformly observable, i.e. v_i - x_i v_z stays away from 0 on average); local, like
the EKF's, and not a certificate over a velocity box (``scheduled.ScheduledGains`` gives that one).

Pure: numpy only, no I/O. The per-frame arithmetic is plain floats.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from rt_pipeline.core.design.uio_matrices import C_IMAGE, ObserverMatrices, observer_matrices
from rt_pipeline.core.model.perspective import fill_jacobians, pixel_to_normalised_covariance
from rt_pipeline.core.observers.interface import Rows
from rt_pipeline.core.observers.uio import as_rows


@dataclass(frozen=True)
class RiccatiOptions:
    """The sensor model the gain comes from. Units: px, s, m/s, rad/s, 1/m (x3 = 1/Z)."""

    pixel_noise_px: float
    K_c: tuple[tuple[float, float, float], ...]
    frame_interval_s: float
    velocity_noise_mps: float = 0.0
    angular_velocity_noise_radps: float = 0.0
    velocity_sample_period_s: float | None = None  # None: the frame interval
    initial_x3_sigma: float = 0.5

    def __post_init__(self) -> None:
        for name in ("pixel_noise_px", "frame_interval_s", "initial_x3_sigma"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        for name in ("velocity_noise_mps", "angular_velocity_noise_radps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if self.velocity_sample_period_s is not None and not self.velocity_sample_period_s > 0.0:
            raise ValueError(f"velocity_sample_period_s must be positive, got {self.velocity_sample_period_s}")


def decoupled_channels(D: ArrayLike) -> tuple[int, int]:
    """(i, j): the image coordinate that carries the depth and the one the unknown input enters, for D = e_j
    (j = 0 or 1). Any other D has no scalar decoupled channel: ValueError."""
    d = np.asarray(D, dtype=float).reshape(3, -1)
    if d.shape[1] != 1:
        raise ValueError(f"the Riccati UIO needs one unknown-input direction (D = e1 or e2), got D of shape {d.shape}")
    d = d[:, 0] / max(float(np.max(np.abs(d))), 1e-300)
    for j in (0, 1):
        unit = np.zeros(3)
        unit[j] = 1.0
        if np.allclose(np.abs(d), unit, atol=1e-12):
            return 1 - j, j
    raise ValueError(f"the Riccati UIO needs D = e1 or e2 (the unknown input in one image coordinate), got "
                     f"D = {d.tolist()}")


def riccati_matrices(D: ArrayLike, k_i: float = 0.0, k_3: float = 0.0, k_j: float = 30.0) -> ObserverMatrices:
    """Eq. 3-6 with A = 0 (it cancels from the error dynamics, ``uio_matrices``), Y = 0 and K[i][i] = k_i,
    K[2][i] = k_3, K[j][j] = k_j (z_j starts at 0 and stays there; k_j only makes N Hurwitz in that direction)."""
    i, j = decoupled_channels(D)
    K = np.zeros((3, 2))
    K[i, i], K[2, i], K[j, j] = k_i, k_3, k_j
    return observer_matrices(np.zeros((3, 3)), C_IMAGE, np.asarray(D, float).reshape(3, 1), K, np.zeros((3, 2)))


class RiccatiGains:
    """The gain policy of the Riccati UIO: K follows (R1) frame by frame (module docstring). ``P`` (p11, p12,
    p22) and ``gain`` (k_i, k_3) can be read after each update."""

    def __init__(self, D: ArrayLike, options: RiccatiOptions, substep_s: float = 1.0 / 300.0) -> None:
        if not (substep_s > 0.0 and math.isfinite(substep_s)):
            raise ValueError(f"substep_s must be positive, got {substep_s}")
        self.channel, self.decoupled = decoupled_channels(D)
        self.matrices = riccati_matrices(D)
        self.substep_s = float(substep_s)
        E = self.matrices.E  # constant: I + C E once
        self._ice = ((1.0 + float(E[0, 0]), float(E[0, 1])), (float(E[1, 0]), 1.0 + float(E[1, 1])))
        self._k_j = float(self.matrices.K[self.decoupled, self.decoupled])
        self._A = as_rows(self.matrices.A, (3, 3))
        self.options = options
        R = pixel_to_normalised_covariance(options.pixel_noise_px, options.K_c)
        i, j = self.channel, self.decoupled
        self._r_i, self._r_j = float(R[i, i]), float(R[j, j])
        self._Rc = self._r_i * options.frame_interval_s
        period = options.velocity_sample_period_s or options.frame_interval_s
        self._s_u = np.array([options.velocity_noise_mps ** 2] * 3 + [options.angular_velocity_noise_radps ** 2] * 3)
        self._s_u = (self._s_u * period).tolist()
        self._F, self._Gu = np.zeros((3, 3)), np.zeros((3, 6))
        self._started = False
        self.P = (self._r_i, 0.0, options.initial_x3_sigma ** 2)
        self.gain = (0.0, 0.0)
        self._N, self._L = as_rows(self.matrices.N, (3, 3)), as_rows(self.matrices.L, (3, 2))

    def restart(self) -> None:
        """Start (or restart after a gap) at a measurement: x_hat_i is y_i again (p11 = R_ii, p12 = 0); a restart
        keeps p22."""
        p22 = self.P[2] if self._started else self.options.initial_x3_sigma ** 2
        self.P = (self._r_i, 0.0, p22)
        self._started = True
        self._set_gain()

    def at(self, u: Sequence[float]) -> tuple[Rows, Rows, Rows]:
        return self._N, self._L, self._A

    def advance(self, dt: float, x_hat: Sequence[float], u: Sequence[float]) -> None:
        """Advance P over the accepted interval (F_s and Q at its start) and take the next gain."""
        Fs, Q = self._noise_model(x_hat, u)
        self._propagate(dt, Fs, Q)
        self._set_gain()

    def _set_gain(self) -> None:
        """K from P (R1); N = -K C and L = K (I + C E) (A = 0) as row tuples for the UIO's step."""
        p11, p12, _ = self.P
        k_i, k_3 = p11 / self._Rc, p12 / self._Rc
        self.gain = (k_i, k_3)
        i, j = self.channel, self.decoupled
        K = [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]
        K[i][i], K[2][i], K[j][j] = k_i, k_3, self._k_j
        ice = self._ice
        self._N = tuple((-row[0], -row[1], 0.0) for row in K)
        self._L = tuple((row[0] * ice[0][0] + row[1] * ice[1][0], row[0] * ice[0][1] + row[1] * ice[1][1])
                        for row in K)

    def _noise_model(self, x_hat: Sequence[float], u: Sequence[float]
                     ) -> tuple[tuple[float, ...], tuple[float, float, float]]:
        """(F_s as f11, f12, f21, f22) and Q (q11, q12, q22) of (R1) at (x_hat, u)."""
        i, j = self.channel, self.decoupled
        F, Gu = self._F, self._Gu
        fill_jacobians(F, Gu, x_hat, u, False)
        s_u = self._s_u
        gi, g3 = Gu[i].tolist(), Gu[2].tolist()
        q11 = sum(a * a * s for a, s in zip(gi, s_u, strict=True))
        q12 = sum(a * b * s for a, b, s in zip(gi, g3, s_u, strict=True))
        q22 = sum(b * b * s for b, s in zip(g3, s_u, strict=True))
        bi, b3, rj = float(F[i, j]), float(F[2, j]), self._r_j * self.options.frame_interval_s
        Fs = (float(F[i, i]), float(F[i, 2]), float(F[2, i]), float(F[2, 2]))
        return Fs, (q11 + bi * bi * rj, q12 + bi * b3 * rj, q22 + b3 * b3 * rj)

    def _propagate(self, dt: float, Fs: tuple[float, ...], Q: tuple[float, float, float]) -> None:
        """(R1) over dt in substeps h no longer than ``substep_s``, each split as half a prediction (P <- Phi P
        Phi' + Q_h/2, Phi and Q_h/2 to second order in h), the measurement's share as a Kalman update with variance
        Rc / h, and the other half prediction (Strang splitting: second order in h, and P stays positive
        definite however stiff the start, where a Runge-Kutta step on (R1) needs h below 1 / sqrt(f12^2 p22 /
        Rc))."""
        f11, f12, f21, f22 = Fs
        n = max(1, math.ceil(dt / self.substep_s - 1e-9))
        h = dt / n
        g = 0.5 * h
        gg = 0.5 * g * g
        a11, a12 = 1.0 + g * f11 + gg * (f11 * f11 + f12 * f21), g * f12 + gg * f12 * (f11 + f22)
        a21, a22 = g * f21 + gg * f21 * (f11 + f22), 1.0 + g * f22 + gg * (f21 * f12 + f22 * f22)
        q11, q12, q22 = Q  # Q g + (F Q + Q F') g^2 / 2: the noise over half a step to second order
        q11, q12, q22 = (g * q11 + gg * 2.0 * (f11 * q11 + f12 * q12),
                         g * q12 + gg * (f11 * q12 + f12 * q22 + q11 * f21 + q12 * f22),
                         g * q22 + gg * 2.0 * (f21 * q12 + f22 * q22))
        r = self._Rc / h

        def predict(p11: float, p12: float, p22: float) -> tuple[float, float, float]:
            b11, b12 = a11 * p11 + a12 * p12, a11 * p12 + a12 * p22  # rows of Phi P
            b21, b22 = a21 * p11 + a22 * p12, a21 * p12 + a22 * p22
            return (b11 * a11 + b12 * a12 + q11, b11 * a21 + b12 * a22 + q12, b21 * a21 + b22 * a22 + q22)

        p1, p2, p3 = self.P
        for _ in range(n):
            p1, p2, p3 = predict(p1, p2, p3)
            s = p1 + r
            p1, p2, p3 = p1 * r / s, p2 * r / s, p3 - p2 * p2 / s
            p1, p2, p3 = predict(p1, p2, p3)
        if math.isfinite(p1 + p2 + p3):
            self.P = (p1, p2, p3)


__all__ = ["RiccatiGains", "RiccatiOptions", "decoupled_channels", "riccati_matrices"]
