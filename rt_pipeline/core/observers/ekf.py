"""Extended Kalman filter on the UIO's state x = [X/Z, Y/Z, 1/Z], as a real-time step object (an alternative
estimator to the unknown input observer of Eq. 3-5, with the same interface).

Model: Eq. 2-12 with the object-velocity terms of Eq. 3-22 (``perspective.state_derivative``)::

    x1' = (x1 vz - vx) x3 + x1 x2 wx - wy - x1^2 wy + x2 wz + (vpx - x1 vpz) x3
    x2' = (x2 vz - vy) x3 + wx + x2^2 wx - x1 x2 wy - x1 wz + (vpy - x2 vpz) x3
    x3' = vz x3^2 + (x2 wx - x1 wy) x3 - vpz x3^2

with u = [v_c, omega] the camera's twist relative to the world in the camera frame (Eq. 2-3), as the
UIO gets it. ``target_model="static"``: v_p = 0 (3 states, Experiment I). ``"random_walk"``: v_p, the target's
velocity in the camera frame, is appended to the state (6 states) and driven by white noise of spectral density
``q_target`` (m^2/s^3 per axis): v_p' = w_target, or v_p' = -omega x v_p + w_target with
``rotate_target_velocity`` (a random walk in the world frame seen from the turning camera). An axis with
q = 0 and initial sigma 0 stays at zero: that is how Assumption 3.1 (e.g. v_py = v_pz = 0 for D = e1) is encoded.

Measurement: y = [x1, x2] + n, the normalised image coordinates (Eq. 2-13: Kc^-1 [u, v, 1]); pixel noise of
sigma px becomes R = sigma^2 K^-1 K^-T with K the upper-left 2x2 of Kc.

Process noise: the measured camera twist is u + w with w white per sample (sigma m/s, rad/s, one sample per
``velocity_sample_period_s``, default the frame interval), i.e. spectral density sigma^2 T; it enters through
G_u = d x'/d u (the interaction matrix in x coordinates), Q_c = G_u S_u G_u^T (+ q_target, + q_state).

Per frame (``update``): the mean is integrated with RK4 substeps no longer than ``substep_s`` (the velocity is
asked for at the stage times, like the UIO; the model has no observer gains in it, so two substeps per 30 Hz frame
are accurate to far below the noise); the covariance with the transition matrix and the discrete process
noise of the Jacobian F over the frame interval, both from one matrix exponential (Van Loan's method) with F and
G_u at the mid-interval state; then the Kalman update on y in Joseph form. Pure numpy; the hot path reuses
preallocated arrays (no large allocation), ``perf_counter_ns`` times each update.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rt_pipeline.core.model.perspective import fill_jacobians, pixel_to_normalised_covariance
from rt_pipeline.core.observers.interface import (
    ObserverStatus,
    VelocityInput,
    position_of,
    refuse_update,
    velocity_function,
)

Array = NDArray[np.float64]

#: The calibrated Kc of Section 5.1 (the one the workstation uses).
THESIS_K_C = ((560.98005, 0.0, 303.91196), (0.0, 749.53852, 345.99906), (0.0, 0.0, 1.0))

TARGET_MODELS = ("static", "random_walk")


def expm(a: ArrayLike) -> Array:
    """Matrix exponential by scaling and squaring of the Taylor series (small dense matrices; no scipy).

    The matrix is scaled by 2^-s so that its infinity norm is at most 0.5; the series is summed until a term
    is below 1e-17 of the sum (at most 30 terms), then squared s times.
    """
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    norm = float(np.max(np.sum(np.abs(a), axis=1))) if a.size else 0.0
    s = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    x = a / (2.0**s)
    result = np.eye(n) + x
    term = x.copy()
    for k in range(2, 31):
        term = term @ x
        term /= k
        result += term
        if np.max(np.abs(term)) <= 1e-17 * max(1.0, float(np.max(np.abs(result)))):
            break
    for _ in range(s):
        result = result @ result
    return result


@dataclass(frozen=True)
class EKFOptions:
    """Noise model and integration of the EKF. Units: px, m/s, rad/s, m^2/s^3, 1/m (x3 = 1/Z)."""

    pixel_noise_px: float = 0.3
    K_c: tuple[tuple[float, float, float], ...] = THESIS_K_C
    velocity_noise_mps: float = 0.0
    angular_velocity_noise_radps: float = 0.0
    velocity_sample_period_s: float | None = None  # None: the frame interval dt given to the filter
    target_model: str = "static"
    q_target: tuple[float, float, float] = (1e-3, 1e-3, 0.0)
    initial_target_velocity_sigma_mps: tuple[float, float, float] = (0.1, 0.1, 0.0)
    rotate_target_velocity: bool = False
    initial_x3_sigma: float = 0.5
    q_state: tuple[float, float, float] = (0.0, 0.0, 0.0)
    substep_s: float = 1.0 / 60.0
    x3_limits: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        for name in ("pixel_noise_px", "velocity_noise_mps", "angular_velocity_noise_radps", "initial_x3_sigma"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if self.pixel_noise_px <= 0.0:
            raise ValueError("pixel_noise_px must be positive (the Kalman update needs R > 0)")
        if self.target_model not in TARGET_MODELS:
            raise ValueError(f"target_model must be one of {TARGET_MODELS}, got {self.target_model!r}")
        for name in ("q_target", "initial_target_velocity_sigma_mps", "q_state"):
            value = getattr(self, name)
            if len(value) != 3 or not all(math.isfinite(v) and v >= 0.0 for v in value):
                raise ValueError(f"{name} must be three finite numbers >= 0, got {value}")
        if not (self.substep_s > 0.0 and math.isfinite(self.substep_s)):
            raise ValueError(f"substep_s must be positive, got {self.substep_s}")
        if self.velocity_sample_period_s is not None and not self.velocity_sample_period_s > 0.0:
            raise ValueError(f"velocity_sample_period_s must be positive, got {self.velocity_sample_period_s}")
        if self.x3_limits is not None and not 0.0 < self.x3_limits[0] < self.x3_limits[1]:
            raise ValueError(f"x3_limits must satisfy 0 < lo < hi, got {self.x3_limits}")
        K = np.asarray(self.K_c, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or abs(np.linalg.det(K[:2, :2])) < 1e-12:
            raise ValueError("K_c must be a finite 3x3 matrix with an invertible upper-left 2x2")

    @property
    def n_states(self) -> int:
        return 6 if self.target_model == "random_walk" else 3


def target_axes_from_D(D: ArrayLike, q: float, sigma0_mps: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(q_target, initial sigma) that let the target move only along the camera axes the UIO's D admits.

    D = e1 (d = v_px x3, Eq. 3-22) gives (q, 0, 0); D = [e1, e2] (v_pz = 0, Assumption 3.1) gives (q, q, 0).
    """
    D = np.asarray(D, dtype=float).reshape(3, -1)
    used = np.any(np.abs(D[:2]) > 1e-12, axis=1)
    q_axes = (q if used[0] else 0.0, q if used[1] else 0.0, 0.0)
    sigma_axes = (sigma0_mps if used[0] else 0.0, sigma0_mps if used[1] else 0.0, 0.0)
    return q_axes, sigma_axes


class ExtendedKalmanFilter:
    """EKF step object with the UIO's interface: ``reset(t, y, x3_hat)``, ``update(t, y, velocity)``,
    ``x_hat``, ``position``; ``velocity`` is [v_c, omega] (6 floats) or a function of time returning it."""

    def __init__(self, options: EKFOptions, dt: float) -> None:
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt (the nominal frame interval) must be positive, got {dt}")
        self.options = options
        self.dt = float(dt)
        self.n = options.n_states
        n = self.n
        self._rotate = options.rotate_target_velocity and n == 6
        self.R = pixel_to_normalised_covariance(options.pixel_noise_px, options.K_c)
        period = options.velocity_sample_period_s or self.dt
        self._s_u = np.array([options.velocity_noise_mps**2] * 3 + [options.angular_velocity_noise_radps**2] * 3)
        self._s_u *= period  # spectral density of the twist noise, (m/s)^2 s and (rad/s)^2 s
        q_diag = list(options.q_state) + (list(options.q_target) if n == 6 else [])
        self._q_diag = np.array(q_diag)
        self._x3_limits = options.x3_limits
        # preallocated work arrays
        self._P = np.zeros((n, n))
        self._F = np.zeros((n, n))
        self._Gu = np.zeros((n, 6))
        self._Qc = np.zeros((n, n))
        self._block = np.zeros((2 * n, 2 * n))
        self._eye = np.eye(n)
        self._initialised = False
        self.t = 0.0
        self.s = [0.0] * n
        self.x_hat = (math.nan, math.nan, math.nan)
        self.innovation = (0.0, 0.0)
        self.nis = math.nan
        self.steps = 0
        self.updates = 0
        self.last_update_ns = 0
        self.max_update_ns = 0

    # -- set-up ---------------------------------------------------------------------------------------
    def reset(self, t: float, y: Sequence[float], x3_hat: float,
              target_velocity: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """Start at time t: x_hat = [y1, y2, x3_hat] (and v_p), P0 = diag(R, sigma_x3^2, sigma_vp^2)."""
        if not x3_hat > 0.0:
            raise ValueError(f"initial x3_hat = 1/Z must be positive, got {x3_hat}")
        o = self.options
        self.s = [float(y[0]), float(y[1]), float(x3_hat)]
        P = self._P
        P.fill(0.0)
        P[:2, :2] = self.R
        P[2, 2] = o.initial_x3_sigma**2
        if self.n == 6:
            self.s += [float(v) for v in target_velocity]
            for i in range(3):
                P[3 + i, 3 + i] = o.initial_target_velocity_sigma_mps[i] ** 2
        self.t = float(t)
        self.x_hat = (self.s[0], self.s[1], self.s[2])
        self._initialised = True

    # -- the model ------------------------------------------------------------------------------------
    def _deriv(self, s: Sequence[float], u: Sequence[float]) -> list[float]:
        vx, vy, vz, wx, wy, wz = u[0], u[1], u[2], u[3], u[4], u[5]
        x1, x2, x3 = s[0], s[1], s[2]
        if self.n == 6:
            vpx, vpy, vpz = s[3], s[4], s[5]
        else:
            vpx = vpy = vpz = 0.0
        d = [
            (x1 * vz - vx + vpx - x1 * vpz) * x3 + x1 * x2 * wx - wy - x1 * x1 * wy + x2 * wz,
            (x2 * vz - vy + vpy - x2 * vpz) * x3 + wx + x2 * x2 * wx - x1 * x2 * wy - x1 * wz,
            (vz - vpz) * x3 * x3 + (x2 * wx - x1 * wy) * x3,
        ]
        if self.n == 6:
            if self._rotate:
                d += [wz * vpy - wy * vpz, wx * vpz - wz * vpx, wy * vpx - wx * vpy]
            else:
                d += [0.0, 0.0, 0.0]
        return d

    def _rk4(self, s: list[float], h: float, ua: Sequence[float], um: Sequence[float],
             ub: Sequence[float]) -> list[float]:
        f = self._deriv
        hh = 0.5 * h
        k1 = f(s, ua)
        k2 = f([a + hh * b for a, b in zip(s, k1, strict=True)], um)
        k3 = f([a + hh * b for a, b in zip(s, k2, strict=True)], um)
        k4 = f([a + h * b for a, b in zip(s, k3, strict=True)], ub)
        c = h / 6.0
        self.steps += 1
        return [a + c * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True)]

    def _propagate_covariance(self, s_mid: Sequence[float], u_mid: Sequence[float], dt: float) -> None:
        """P <- Phi P Phi^T + Q_d, Phi = exp(F dt) and Q_d = int exp(F s) Q_c exp(F^T s) ds (Van Loan)."""
        n = self.n
        F, Gu, Qc, B = self._F, self._Gu, self._Qc, self._block
        fill_jacobians(F, Gu, s_mid, u_mid, self._rotate)
        np.matmul(Gu * self._s_u, Gu.T, out=Qc)
        Qc[np.diag_indices(n)] += self._q_diag
        B[:n, :n] = F
        B[:n, :n] *= -dt
        B[:n, n:] = Qc
        B[:n, n:] *= dt
        B[n:, :n] = 0.0
        B[n:, n:] = F.T
        B[n:, n:] *= dt
        E = expm(B)
        Phi = E[n:, n:].T
        Qd = Phi @ E[:n, n:]
        P = Phi @ self._P @ Phi.T
        P += Qd
        self._P[...] = 0.5 * (P + P.T)

    # -- per measurement ------------------------------------------------------------------------------
    def update(self, t: float, y: Sequence[float], velocity: VelocityInput) -> ObserverStatus:
        """Predict from the previous measurement time to t, then update on y = [x1, x2] (normalised)."""
        start = time.perf_counter_ns()
        refused = refuse_update(self._initialised, self.t, t, y)
        if refused is not None:
            return refused
        t0 = self.t
        dt = t - t0
        y1, y2 = float(y[0]), float(y[1])
        velocity_at = velocity_function(velocity)
        n_sub = max(1, math.ceil(dt / self.options.substep_s - 1e-9))
        h = dt / n_sub
        s0 = self.s
        s = s0
        ua = velocity_at(t0)
        for i in range(n_sub):
            ta = t0 + i * h
            um = velocity_at(ta + 0.5 * h)
            ub = velocity_at(ta + h)
            s = self._rk4(s, h, ua, um, ub)
            ua = ub
        if not all(math.isfinite(v) for v in s):
            return ObserverStatus.NON_FINITE
        saved_P = self._P.copy()
        s_mid = [0.5 * (a + b) for a, b in zip(s0, s, strict=True)]
        self._propagate_covariance(s_mid, velocity_at(t0 + 0.5 * dt), dt)
        # Kalman update, H = [I2 0]: S = P[:2, :2] + R, K = P[:, :2] S^-1, Joseph form
        P = self._P
        r1, r2 = y1 - s[0], y2 - s[1]
        S00, S01, S11 = P[0, 0] + self.R[0, 0], P[0, 1] + self.R[0, 1], P[1, 1] + self.R[1, 1]
        det = S00 * S11 - S01 * S01
        if not (det > 0.0 and math.isfinite(det)):
            self._P[...] = saved_P
            return ObserverStatus.NON_FINITE
        i00, i01, i11 = S11 / det, -S01 / det, S00 / det
        Kg = P[:, :2] @ np.array([[i00, i01], [i01, i11]])
        s = [v + Kg[k, 0] * r1 + Kg[k, 1] * r2 for k, v in enumerate(s)]
        IKH = self._eye.copy()
        IKH[:, :2] -= Kg
        P_new = IKH @ P @ IKH.T + Kg @ self.R @ Kg.T
        self._P[...] = 0.5 * (P_new + P_new.T)
        self.innovation = (r1, r2)
        self.nis = r1 * (i00 * r1 + i01 * r2) + r2 * (i01 * r1 + i11 * r2)
        status = ObserverStatus.OK
        if self._x3_limits is not None and not self._x3_limits[0] <= s[2] <= self._x3_limits[1]:
            s[2] = min(max(s[2], self._x3_limits[0]), self._x3_limits[1])
            status = ObserverStatus.DEPTH_CLAMPED
        self.s = s
        self.x_hat = (s[0], s[1], s[2])
        self.t = float(t)
        self.updates += 1
        elapsed = time.perf_counter_ns() - start
        self.last_update_ns = elapsed
        self.max_update_ns = max(self.max_update_ns, elapsed)
        if not s[2] > 0.0:
            return ObserverStatus.DEPTH_NOT_POSITIVE
        return status

    # -- read-out -------------------------------------------------------------------------------------
    @property
    def position(self) -> tuple[float, float, float]:
        """Estimated camera-frame position (``uio.position_of``)."""
        return position_of(self.x_hat)

    @property
    def covariance(self) -> Array:
        """The state covariance (a read-only view; 3x3, or 6x6 with the target velocity)."""
        view = self._P.view()
        view.flags.writeable = False
        return view

    @property
    def target_velocity(self) -> tuple[float, float, float]:
        """Estimated v_p in the camera frame (zeros for the static model)."""
        return (self.s[3], self.s[4], self.s[5]) if self.n == 6 else (0.0, 0.0, 0.0)

    def position_covariance(self) -> Array:
        """Covariance of [X, Y, Z] by first-order propagation through r = [x1/x3, x2/x3, 1/x3]."""
        x1, x2, x3 = self.x_hat
        J = np.array([[1.0 / x3, 0.0, -x1 / x3**2], [0.0, 1.0 / x3, -x2 / x3**2], [0.0, 0.0, -1.0 / x3**2]])
        return J @ self._P[:3, :3] @ J.T
