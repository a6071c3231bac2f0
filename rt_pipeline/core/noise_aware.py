"""Noise-aware gain design for the UIO of Eq. 3-5/3-6: a certified decay rate for the real error dynamics and a
bound on the L2 (H-infinity) gain, or on the RMS error, from measurement noise to the estimation error (Jang
2012, Sections 3.2-3.6).

Same parametrisation as ``lmi_design``: ``E = F + Y G`` (Eq. 3-6), ``M = I + E C``, ``N = M A - K C``,
``L = K (I + C E) - M A E``; decision variables ``P``, ``P_K = P K``.

The real error dynamics (DESIGN.md section 5, Eq. 3-11 with noise). With y = C x + n (pixel noise through Kc)
and the measured twist u + w (velocity noise), zeta = z - M x obeys, to first order in n and w::

    zeta' = N_r zeta + B_n n + M B_u w + M phi,         e = x_hat - x = zeta - E n          (1)
    N_r   = -K C + M J0                                  (A cancels: N_r = N + M (J0 - A))
    B_n   = K (I + C E) - M J0 E + M G                   (= L - M (J0 - A) E + M G)
    phi   = f(x_hat, u + w) - f(x, u + w) - J0 e,        ||phi|| <= beta ||e||                  (2)

with J0 = df/dx at the operating point (x0, u0), G = dg/dy (``uio_matrices.omega_jacobian``) and
B_u = d(f + g)/du (the interaction matrix in x coordinates). ``phi`` is the part of f that J0 misses; (2) is
the Lipschitz condition of Eq. 3-3 for f - J0 x, and ``remainder_bound`` computes an honest beta for a box of
states and measured twists (a vertex enumeration: df/dx is multi-affine). With planar camera motion
(v_cz = omega_x = omega_y = 0) f is linear in x and phi = 0 exactly.

LMIs (S-procedure for (2), multipliers tau1, tau2 >= 0; V = zeta^T P zeta):

- decay (no noise, zeta = e): [[He(P N_r) + 2 alpha P + tau1 beta^2 I, P M], [M^T P, -tau1 I]] < 0
  certifies V' <= -2 alpha V, ||e(t)|| <= sqrt(cond P) ||e(0)|| exp(-alpha t), as ``DesignOptions.decay_rate``.
  (This is Eq. 3-23 with the S-procedure's free multiplier in place of the thesis's fixed split of
  gamma1 and gamma2: for the same beta it is less conservative by sqrt(2).)
- gain (bounded real lemma, xi = [zeta, phi, n~, w~], n = S_n n~, w = S_w w~ in units of the noise sigmas)::

      [[ Omega + tau2 beta^2 C_e^T C_e,  (H C_e)^T ],
       [ H C_e,                          -I        ]] < 0,     C_e = [I, 0, -E S_n, 0]
      Omega = [[He(P N_r), P M, P B_n S_n, P M B_u S_w], [., -tau2 I, 0, 0], [., 0, -g I, 0], [., 0, 0, -g I]]

  certifies ||H e||_2 <= gamma ||[n~; w~]||_2 with gamma = sqrt(g). H = dr/dx at x0 (``error_in_metres``),
  so gamma is in metres per noise signal of RMS one sigma (the worst case over frequency). ``objective="hinf"``
  minimises g.
- RMS (``objective="h2"``, guaranteed cost): [[He(P N_r) + H^T H + tau2 beta^2 I, P M], [M^T P, -tau2 I]] < 0
  makes P an upper bound of the (robust) observability Gramian, so with [[Z, (P B)^T], [P B, P]] >= 0,
  B = [B_n S_n, M B_u S_w], the steady-state RMS of H e for per-frame white noise is at most
  sqrt(T trace Z + trace(H E R E^T H^T)); minimise trace Z. This is the number that matters for white noise:
  with velocity noise the L2 gain's worst case is the low-frequency parallax bias (dZ/Z ~ dv/v), which no gain
  reduces, so gamma is almost flat in Y32 while the RMS error is not.

``noise_covariance`` evaluates given gains without any LMI (continuous or exactly frame-sampled Lyapunov
equation), ``evaluate_gains`` certifies given gains (e.g. lmi_design's), ``pareto_front`` sweeps decay rates.

The LMIs are affine in (P, P_K, tau, g, Z) for a fixed Y but not jointly in Y (P B_n contains P K C Y G and
P M J0 Y G): the design is convex in (P, K) for each Y, and Y is chosen by a bounded one-dimensional
search. The search is over the entry that sets the depth rate: with the thesis's structure
Y = [-U; y32] U^T (U spanning the range of G; for D = e1, Y = [[0, 0], [0, -1], [0, y32]], which the LMI of
lmi_design also lands on), M's first two rows vanish, the lateral estimates follow y, and the depth error obeys
e3' = -K3 C e - y32 * p * e3 with p the parallax velocity (v_cy for D = e1). So the certified decay is at most
about |y32 p| (depth is observable only through parallax), while the depth noise grows with |y32|: the
trade-off that ``pareto_front`` maps. Every design is re-checked in numpy (eigenvalues of both LMI blocks,
P > 0, the identities of Eq. 3-8/3-9, and the linear part's frequency sweep below gamma, or its exact Lyapunov
RMS below the RMS bound). Clarabel first, SCS second (with a wider margin), as lmi_design. Pure numpy/cvxpy
(the matrix exponential is ``ekf.expm``); no I/O.
"""

from __future__ import annotations

import itertools
import math
import time
import warnings
from dataclasses import dataclass, field, replace

import cvxpy as cp
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rt_pipeline.core.ekf import THESIS_K_C, expm
from rt_pipeline.core.lmi_design import SOLVERS, solve_problem
from rt_pipeline.core.perspective import f_jacobian
from rt_pipeline.core.uio_matrices import (
    C_IMAGE,
    ObserverMatrices,
    check_identities,
    observer_matrices,
    omega_jacobian,
    separation_matrices,
)

Array = NDArray[np.float64]


# -- operating point, noise, region ----------------------------------------------------------------------
def twist_jacobian(x: ArrayLike) -> Array:
    """B_u = d(f + g)/du (3x6) at x (Eq. 2-12): how an error in the measured twist [v_c, omega] enters x'."""
    x1, x2, x3 = np.asarray(x, dtype=float)
    return np.array([
        [-x3, 0.0, x1 * x3, x1 * x2, -(1.0 + x1 * x1), x2],
        [0.0, -x3, x2 * x3, 1.0 + x2 * x2, -x1 * x2, -x1],
        [0.0, 0.0, x3 * x3, x2 * x3, -x1 * x3, 0.0],
    ])


def position_jacobian(x: ArrayLike) -> Array:
    """dr/dx (3x3) of r = [x1/x3, x2/x3, 1/x3] (inverse of Eq. 2-8): x-errors to metres at x."""
    x1, x2, x3 = np.asarray(x, dtype=float)
    return np.array([[1.0 / x3, 0.0, -x1 / x3**2], [0.0, 1.0 / x3, -x2 / x3**2], [0.0, 0.0, -1.0 / x3**2]])


@dataclass(frozen=True)
class OperatingPoint:
    """The nominal state x0 = [X/Z, Y/Z, 1/Z] and camera twist u0 = [v_c, omega] (camera frame) of a design."""

    x: tuple[float, float, float]
    u: tuple[float, float, float, float, float, float]

    def __post_init__(self) -> None:
        if len(self.x) != 3 or len(self.u) != 6:
            raise ValueError(f"x needs 3 entries and u 6, got {len(self.x)} and {len(self.u)}")
        if not all(math.isfinite(v) for v in (*self.x, *self.u)):
            raise ValueError("operating point has a non-finite entry")
        if not self.x[2] > 0.0:
            raise ValueError(f"x3 = 1/Z must be positive, got {self.x[2]}")

    @classmethod
    def from_position(cls, r: ArrayLike, v_c: ArrayLike, omega: ArrayLike) -> OperatingPoint:
        X, Y, Z = (float(v) for v in np.asarray(r, dtype=float))
        return cls((X / Z, Y / Z, 1.0 / Z), tuple(float(v) for v in (*v_c, *omega)))  # type: ignore[arg-type]

    @property
    def jacobian(self) -> Array:
        """J0 = df/dx at (x0, u0): the real linearisation (Eq. 2-12)."""
        return f_jacobian(self.x, self.u)


@dataclass(frozen=True)
class NoiseModel:
    """Measurement noise: pixel noise (sigma px, isotropic, through Kc) per frame, and white noise on the measured
    twist (sigma per sample, one sample per frame). As continuous-time white noise a per-frame sigma has the
    spectral density sigma^2 T (T = frame_period_s)."""

    pixel_noise_px: float = 0.3
    K_c: tuple[tuple[float, float, float], ...] = THESIS_K_C
    frame_period_s: float = 1.0 / 30.0
    velocity_noise_mps: float = 0.0
    angular_velocity_noise_radps: float = 0.0

    def __post_init__(self) -> None:
        for name in ("pixel_noise_px", "velocity_noise_mps", "angular_velocity_noise_radps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not self.frame_period_s > 0.0:
            raise ValueError(f"frame_period_s must be positive, got {self.frame_period_s}")

    @property
    def pixel_scale(self) -> Array:
        """S_n (2x2) with n = S_n n~ for unit n~: sigma K^-1 (upper-left 2x2 of Kc)."""
        return self.pixel_noise_px * np.linalg.inv(np.asarray(self.K_c, dtype=float)[:2, :2])

    @property
    def pixel_covariance(self) -> Array:
        """Covariance of the normalised coordinates per frame (2x2)."""
        S = self.pixel_scale
        return S @ S.T

    @property
    def velocity_scale(self) -> Array:
        """S_w (6x6 diagonal): sigma of the measured [v_c, omega] per sample."""
        return np.diag([self.velocity_noise_mps] * 3 + [self.angular_velocity_noise_radps] * 3)

    @property
    def has_velocity_noise(self) -> bool:
        return self.velocity_noise_mps > 0.0 or self.angular_velocity_noise_radps > 0.0


@dataclass(frozen=True)
class OperatingRegion:
    """A box of states (Assumptions 2.2, 2.3) and measured twists (Assumption 2.1) for an honest beta."""

    x1: tuple[float, float]
    x2: tuple[float, float]
    x3: tuple[float, float]
    u_lo: tuple[float, float, float, float, float, float]
    u_hi: tuple[float, float, float, float, float, float]

    def __post_init__(self) -> None:
        for name, (lo, hi) in (("x1", self.x1), ("x2", self.x2), ("x3", self.x3)):
            if not lo <= hi:
                raise ValueError(f"{name}: lower bound {lo} above upper bound {hi}")
        if len(self.u_lo) != 6 or len(self.u_hi) != 6 or any(a > b for a, b in zip(self.u_lo, self.u_hi, strict=True)):
            raise ValueError("u_lo and u_hi need 6 entries each with u_lo <= u_hi")

    @classmethod
    def around(cls, point: OperatingPoint, x1: tuple[float, float], x2: tuple[float, float],
               x3: tuple[float, float], linear_dev_mps: float, angular_dev_radps: float) -> OperatingRegion:
        """States in the given box, measured twist within +-dev of the point's twist on every axis."""
        dev = [linear_dev_mps] * 3 + [angular_dev_radps] * 3
        return cls(x1, x2, x3, tuple(u - d for u, d in zip(point.u, dev, strict=True)),  # type: ignore[arg-type]
                   tuple(u + d for u, d in zip(point.u, dev, strict=True)))  # type: ignore[arg-type]


def remainder_bound(J0: ArrayLike, region: OperatingRegion) -> float:
    """beta = sup ||df/dx(x, u) - J0||_2 over the region: by the mean value theorem on the convex box, a bound
    on ||f(x_hat, u) - f(x, u) - J0 e|| / ||e|| for x, x_hat in the box (the honest beta of Eq. 3-3).

    df/dx is affine in each of x1, x2, x3, u separately, so the (convex) spectral norm peaks at a vertex.
    """
    J0 = np.asarray(J0, dtype=float)
    ranges = [region.x1, region.x2, region.x3, *zip(region.u_lo, region.u_hi, strict=True)]
    ranges = [(lo,) if lo == hi else (lo, hi) for lo, hi in ranges]
    best = 0.0
    for x1, x2, x3, *u in itertools.product(*ranges):
        best = max(best, float(np.linalg.norm(f_jacobian((x1, x2, x3), u) - J0, 2)))
    return best


# -- the structure of Y ------------------------------------------------------------------------------------
def free_directions(C: ArrayLike, D: ArrayLike) -> Array:
    """U (p x r): an orthonormal basis of the range of G = I - (CD)(CD)^+, so that Y G = (Y U) U^T.

    Each column is signed so that its largest entry is positive (for D = e1, U = e2).
    """
    _, G = separation_matrices(C, D)
    w, V = np.linalg.eigh(0.5 * (G + G.T))
    U = V[:, w > 0.5]
    for j in range(U.shape[1]):
        if U[np.argmax(np.abs(U[:, j])), j] < 0:
            U[:, j] = -U[:, j]
    return U


def thesis_structure_Y(C: ArrayLike, D: ArrayLike, y32: float) -> Array:
    """Y = [-U; y32 U^T] (3x2): M's rows 1-2 vanish (the lateral estimates follow y), depth gain y32.

    For D = e1: [[0, 0], [0, -1], [0, y32]] (the thesis's Y, Section 5.2); for D = e2: [[-1, 0], [0, 0], [y32, 0]].
    """
    U = free_directions(C, D)
    if U.shape[1] != 1:
        raise ValueError(f"the thesis structure needs one free direction of Y (nd = 1), got {U.shape[1]}")
    Yfree = np.vstack([-U, [[y32]]])
    return Yfree @ U.T


def parallax_rate(C: ArrayLike, D: ArrayLike, J0: ArrayLike) -> tuple[float, float]:
    """(r0, p) with depth rate -(M J0)_33 = r0 + y32 p for the thesis structure of Y.

    p is the parallax velocity that makes depth observable (v_cy for D = e1, v_cx for D = e2, at v_cz = 0).
    """
    C = np.asarray(C, dtype=float)
    J0 = np.asarray(J0, dtype=float)
    F, _ = separation_matrices(C, D)
    U = free_directions(C, D)
    r0 = -(J0[2, 2] + F[2] @ J0[:2, 2])
    p = -float(U[:, 0] @ J0[:2, 2])
    return float(r0), p


# -- the linearised error and its noise --------------------------------------------------------------------
@dataclass(frozen=True)
class LinearisedError:
    """Eq. (1) at an operating point: zeta' = A zeta + B_pixel n + B_velocity w, e = zeta - E n; r-error = H e."""

    A: Array
    B_pixel: Array
    B_velocity: Array
    E: Array
    M: Array
    H: Array


def linearised_error(K: ArrayLike, Y: ArrayLike, D: ArrayLike, point: OperatingPoint,
                     C: ArrayLike = C_IMAGE) -> LinearisedError:
    """The real error dynamics of gains (K, Y) linearised at the operating point (Eq. 1; A cancels)."""
    C = np.asarray(C, dtype=float)
    J0 = point.jacobian
    m = observer_matrices(J0, C, D, K, Y)  # with A = J0, N is the real N_r
    Gy = omega_jacobian(point.x[:2], point.u)
    B_pixel = m.K @ (np.eye(C.shape[0]) + C @ m.E) - m.M @ J0 @ m.E + m.M @ Gy
    return LinearisedError(m.N, B_pixel, m.M @ twist_jacobian(point.x), m.E, m.M, position_jacobian(point.x))


def solve_continuous_lyapunov(a: ArrayLike, q: ArrayLike) -> Array:
    """X with A X + X A^T + Q = 0 (Kronecker form; small matrices)."""
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    eye = np.eye(n)
    x = np.linalg.solve(np.kron(eye, a) + np.kron(a, eye), -np.asarray(q, dtype=float).reshape(-1, order="F"))
    x = x.reshape(n, n, order="F")
    return 0.5 * (x + x.T)


def solve_discrete_lyapunov(a: ArrayLike, q: ArrayLike) -> Array:
    """X with X = A X A^T + Q (Kronecker form; small matrices)."""
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    x = np.linalg.solve(np.eye(n * n) - np.kron(a, a), np.asarray(q, dtype=float).reshape(-1, order="F"))
    x = x.reshape(n, n, order="F")
    return 0.5 * (x + x.T)


def _hold_integrals(A: Array, B: Array, T: float) -> tuple[Array, Array, Array]:
    """Phi = e^{AT}, G0 = int_0^T e^{A(T-s)} B (1 - s/T) ds, G1 = int_0^T e^{A(T-s)} B s/T ds (by one exponential)."""
    n, m = B.shape
    blk = np.zeros((n + 2 * m, n + 2 * m))
    blk[:n, :n] = A * T
    blk[:n, n:n + m] = B * T
    blk[n:n + m, n + m:] = np.eye(m)
    E = expm(blk)
    Phi = E[:n, :n]
    whole = E[:n, n:n + m]  # int_0^T e^{A(T-s)} B ds
    ramp = E[:n, n + m:]  # int_0^T e^{A(T-s)} B s/T ds (the block is [[A, B, 0], [0, 0, I/T], [0, 0, 0]] T)
    return Phi, whole - ramp, ramp


@dataclass(frozen=True)
class NoiseCovariance:
    """Steady-state covariance of the estimation error at the frame times for white measurement noise.

    ``x``: of e = x_hat - x (x coordinates); ``position``: of r_hat - r at the operating point (m^2), and
    ``rms_position_m`` its square-rooted diagonal; ``x_pixel``/``x_velocity``: the two noise sources' shares.
    """

    x: Array
    position: Array
    rms_position_m: Array
    x_pixel: Array
    x_velocity: Array
    method: str


def noise_covariance(K: ArrayLike, Y: ArrayLike, D: ArrayLike, point: OperatingPoint, noise: NoiseModel,
                     C: ArrayLike = C_IMAGE, hold: str = "linear", method: str = "continuous") -> NoiseCovariance:
    """Steady-state error covariance of the linearised error (Eq. 1) for per-frame white noise.

    The observer sees y_k = C x_k + n_k at the frame times, interpolated linearly (``hold="linear"``, the UIO's
    default) or held (``"zoh"``) in between, and the twist noise held over each frame.

    ``method="continuous"``: Lyapunov equation A S + S A^T + B W B^T = 0 with the white-noise densities
    W = sigma^2 T, then e = zeta - E n at the frame time: Sigma_e = S + E R E^T - (G1 R E^T + E R G1^T) with
    G1 ~ (T/2) B_n the share of the newest sample n_k in zeta_k (linear hold; 0 for zoh). Accurate while the
    error dynamics are slow against the frame rate.
    ``method="sampled"``: exact for that sampling: zeta_{k+1} = Phi zeta_k + G0 n_k + G1 n_{k+1} + Gw w_k,
    a discrete Lyapunov equation.
    """
    if hold not in ("linear", "zoh"):
        raise ValueError(f"hold must be 'linear' or 'zoh', got {hold!r}")
    if method not in ("continuous", "sampled"):
        raise ValueError(f"method must be 'continuous' or 'sampled', got {method!r}")
    lin = linearised_error(K, Y, D, point, C)
    T = noise.frame_period_s
    R = noise.pixel_covariance
    Rw = noise.velocity_scale**2
    if np.max(np.linalg.eigvals(lin.A).real) >= 0.0:
        raise ValueError("the error dynamics -K C + M J0 are not stable at this operating point: no steady state")
    if method == "continuous":
        S_pix = solve_continuous_lyapunov(lin.A, lin.B_pixel @ (R * T) @ lin.B_pixel.T)
        S_vel = solve_continuous_lyapunov(lin.A, lin.B_velocity @ (Rw * T) @ lin.B_velocity.T)
        G1 = 0.5 * T * lin.B_pixel if hold == "linear" else np.zeros_like(lin.B_pixel)
    else:
        Phi, G0, G1 = _hold_integrals(lin.A, lin.B_pixel, T)
        if hold == "zoh":
            G0, G1 = G0 + G1, np.zeros_like(G1)
        Q = G0 @ R @ G0.T + G1 @ R @ G1.T + Phi @ G1 @ R @ G0.T + G0 @ R @ G1.T @ Phi.T
        S_pix = solve_discrete_lyapunov(Phi, Q)
        _, W0, W1 = _hold_integrals(lin.A, lin.B_velocity, T)
        Gw = W0 + W1
        S_vel = solve_discrete_lyapunov(Phi, Gw @ Rw @ Gw.T)
    cross = G1 @ R @ lin.E.T
    x_pixel = S_pix + lin.E @ R @ lin.E.T - cross - cross.T
    x_pixel = 0.5 * (x_pixel + x_pixel.T)
    total = x_pixel + S_vel
    pos = lin.H @ total @ lin.H.T
    return NoiseCovariance(total, pos, np.sqrt(np.diag(pos)), x_pixel, S_vel, method)


def linear_hinf_norm(lin: LinearisedError, noise: NoiseModel, H: ArrayLike | None = None,
                     frequencies: ArrayLike | None = None) -> float:
    """max over a frequency grid of sigma_max(T(jw)), T the map [n~, w~] -> H e of Eq. 1 with phi = 0.

    A lower bound on the H-infinity norm of the linear part (which gamma must exceed); w = 0 and w = inf
    are included.
    """
    H = lin.H if H is None else np.asarray(H, dtype=float)
    B = [lin.B_pixel @ noise.pixel_scale]
    Dff = [-lin.E @ noise.pixel_scale]
    if noise.has_velocity_noise:
        B.append(lin.B_velocity @ noise.velocity_scale)
        Dff.append(np.zeros((3, 6)))
    Bm, Dm = np.hstack(B), H @ np.hstack(Dff)
    w = np.concatenate([[0.0], np.logspace(-4, 4, 801)]) if frequencies is None else np.asarray(frequencies)
    best = float(np.linalg.norm(Dm, 2))
    eye = np.eye(lin.A.shape[0])
    for omega in w:
        T = H @ np.linalg.solve(1j * omega * eye - lin.A, Bm) + Dm
        best = max(best, float(np.linalg.norm(T, 2)))
    return best


# -- options and results -----------------------------------------------------------------------------------
OBJECTIVES = ("hinf", "h2")


@dataclass(frozen=True)
class NoiseAwareOptions:
    """Options of the noise-aware design.

    decay_rate: alpha (1/s), the required rate of ||e|| (V' <= -2 alpha V, as ``DesignOptions.decay_rate``).
    beta: the bound (2) on the part of f that J0 misses; None: ``remainder_bound(J0, region)``.
    region: the box the design must hold in; with it, the result says whether beta covers it.
    objective: ``"hinf"`` minimises the L2 gain gamma (the worst case over frequency); ``"h2"`` minimises a
    certified bound on the steady-state RMS position error for white noise (the covariance of
    ``noise_covariance``, continuous form). With velocity noise the worst case of ``"hinf"`` is the
    low-frequency parallax bias (dZ/Z ~ dv/v), which no gain reduces, so gamma is nearly flat in Y32 and only
    ``"h2"`` sees the high-frequency pixel noise that a large Y32 lets through.
    y_free: fix Y's free column(s) Y U (3 x r, flattened; for D = e1 (Y12, Y22, Y32)): then only K is designed.
    Otherwise the thesis structure is used and |Y32| is searched in ``y32_range``: ``search_points`` on a log
    grid, then ``refine_iterations`` bisection steps on the feasibility boundary below the best point (where the
    optimum usually is: the objective grows with Y32 once the decay rate is met) and as many golden-section steps.
    """

    decay_rate: float
    beta: float | None = 0.0
    noise: NoiseModel = field(default_factory=NoiseModel)
    region: OperatingRegion | None = None
    objective: str = "hinf"
    error_in_metres: bool = True
    y_free: tuple[float, ...] | None = None
    y32_range: tuple[float, float] = (0.01, 1000.0)
    search_points: int = 13
    refine_iterations: int = 14
    margin: float = 1e-6
    solvers: tuple[str, ...] = SOLVERS
    check_tol: float = 1e-9

    def __post_init__(self) -> None:
        if not (math.isfinite(self.decay_rate) and self.decay_rate >= 0.0):
            raise ValueError(f"decay_rate must be finite and >= 0, got {self.decay_rate}")
        if self.beta is None and self.region is None:
            raise ValueError("beta = None needs a region to derive it from")
        if self.beta is not None and not (math.isfinite(self.beta) and self.beta >= 0.0):
            raise ValueError(f"beta must be finite and >= 0, got {self.beta}")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        lo, hi = self.y32_range
        if not 0.0 < lo < hi:
            raise ValueError(f"y32_range must satisfy 0 < lo < hi, got {self.y32_range}")
        if self.search_points < 2 or self.refine_iterations < 0:
            raise ValueError("search_points must be >= 2 and refine_iterations >= 0")
        unknown = [s for s in self.solvers if s not in SOLVERS]
        if unknown or not self.solvers:
            raise ValueError(f"solvers must be a non-empty subset of {SOLVERS}, got {self.solvers}")


@dataclass(frozen=True)
class NoiseAwareCheck:
    """Independent numpy check of a design: the decay block, the objective's block (gain block for "hinf",
    guaranteed-cost block for "h2"), P, the identities, and the certified number against the linear system
    (frequency sweep below gamma; exact Lyapunov RMS below the "h2" bound)."""

    decay_lmi_max_eig: float
    objective_lmi_max_eig: float
    p_min_eig: float
    error_max_real_eig: float
    md_residual: float
    identity_residual: float
    linear_hinf: float
    linear_rms_m: float
    passed: bool
    failures: tuple[str, ...]


@dataclass(frozen=True)
class NoiseAwareDesign:
    """Result of ``design_noise_aware`` / ``evaluate_gains``. When ``feasible`` is False, ``reason`` says why.

    gamma: certified L2 gain (m per noise signal of RMS one sigma with ``error_in_metres``, else x-units); for
    an "h2" design it is certified afterwards for the chosen gains, at up to 1 % below alpha (inf if that fails).
    rms_bound_m: ("h2") certified bound on the RMS position error for white noise (continuous form, without the
    newest-frame cross term that ``noise_covariance`` adds); rms_position_m: ``noise_covariance`` per axis.
    certified_error_rate: alpha certified by (P, K, Y) alone (maximised over the multiplier, numpy);
    ``certified_lyapunov_rate`` = 2 alpha is the number ``GainDesign.certified_decay_rate`` reports.
    depth_rate: -(M J0)_33, the parallax rate the depth error has (about Y32 |v_cy| for D = e1); y32: Y32.
    beta_required / covers_region: the honest beta of the region, and whether the beta used covers it.
    """

    feasible: bool
    reason: str
    options: NoiseAwareOptions
    point: OperatingPoint
    beta: float
    K: Array | None = None
    Y: Array | None = None
    P: Array | None = None
    matrices: ObserverMatrices | None = None
    gamma: float = math.inf
    rms_bound_m: float = math.nan
    rms_position_m: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    certified_error_rate: float = math.nan
    depth_rate: float = math.nan
    y32: float = math.nan
    tau_decay: float = math.nan
    tau_objective: float = math.nan
    check: NoiseAwareCheck | None = None
    beta_required: float | None = None
    covers_region: bool | None = None
    solver: str = ""
    solve_time_s: float = 0.0
    searched: tuple[tuple[float, float], ...] = ()
    attempts: tuple[str, ...] = ()

    @property
    def certified_lyapunov_rate(self) -> float:
        return 2.0 * self.certified_error_rate

    @property
    def objective_value(self) -> float:
        return self.gamma if self.options.objective == "hinf" else self.rms_bound_m


# -- the LMIs, as numpy blocks (the independent check) -----------------------------------------------------
@dataclass(frozen=True)
class _Setting:
    """Everything the LMIs need that does not depend on (P, K): built once per design."""

    C: Array
    D: Array
    J0: Array
    Gy: Array
    Bu: Array
    H: Array  # output weight, scaled by 1/out_scale
    S_n: Array  # pixel scale, by 1/in_scale
    S_w: Array | None
    beta: float
    in_scale: float
    out_scale: float
    frame_period_s: float
    R: Array  # per-frame covariance of the normalised coordinates (unscaled)


def _setting(C: Array, D: Array, point: OperatingPoint, options: NoiseAwareOptions, beta: float) -> _Setting:
    noise = options.noise
    H = position_jacobian(point.x) if options.error_in_metres else np.eye(3)
    S_n = noise.pixel_scale
    S_w = noise.velocity_scale if noise.has_velocity_noise else None
    in_scale = max(float(np.linalg.norm(S_n, 2)), float(np.linalg.norm(S_w, 2)) if S_w is not None else 0.0)
    if not in_scale > 0.0:
        raise ValueError("the noise model has no noise (pixel_noise_px = 0 and no velocity noise)")
    out_scale = float(np.linalg.norm(H, 2))
    return _Setting(C, D, point.jacobian, omega_jacobian(point.x[:2], point.u), twist_jacobian(point.x),
                    H / out_scale, S_n / in_scale, None if S_w is None else S_w / in_scale, beta, in_scale, out_scale,
                    noise.frame_period_s, noise.pixel_covariance)


def _pixel_input(st: _Setting, m: ObserverMatrices) -> Array:
    """B_n of Eq. 1: K (I + C E) - M J0 E + M G."""
    return m.K @ (np.eye(2) + st.C @ m.E) - m.M @ st.J0 @ m.E + m.M @ st.Gy


def _decay_block(st: _Setting, m: ObserverMatrices, P: Array, alpha: float, tau1: float) -> Array:
    eye = np.eye(3)
    PN = P @ (-m.K @ st.C + m.M @ st.J0)
    PM = P @ m.M
    D11 = PN + PN.T + 2.0 * alpha * P
    block = np.block([[D11 + tau1 * st.beta**2 * eye, PM], [PM.T, -tau1 * eye]]) if st.beta > 0.0 else D11
    return 0.5 * (block + block.T)


def _gain_block(st: _Setting, m: ObserverMatrices, P: Array, tau2: float, g: float) -> Array:
    """The bounded-real-lemma block of the module docstring, xi = [zeta, phi (beta > 0), n~, w~ (velocity noise)]."""
    n = 3
    eye = np.eye(n)
    beta = st.beta
    PN = P @ (-m.K @ st.C + m.M @ st.J0)
    PM = P @ m.M
    columns = [(PM, n, -tau2)] if beta > 0.0 else []
    columns.append((P @ _pixel_input(st, m) @ st.S_n, 2, -g))
    if st.S_w is not None:
        columns.append((PM @ st.Bu @ st.S_w, 6, -g))
    k = n + sum(c[1] for c in columns)
    Om = np.zeros((k, k))
    Om[:n, :n] = PN + PN.T
    Ce = np.zeros((n, k))
    Ce[:, :n] = eye
    i = n
    for coupling, size, diagonal in columns:
        Om[:n, i:i + size] = coupling
        Om[i:i + size, :n] = coupling.T
        Om[i:i + size, i:i + size] = diagonal * np.eye(size)
        if size == 2:
            Ce[:, i:i + 2] = -m.E @ st.S_n
        i += size
    if beta > 0.0:
        Om += tau2 * beta**2 * (Ce.T @ Ce)
    HC = st.H @ Ce
    gain = np.block([[Om, HC.T], [HC, -eye]])
    return 0.5 * (gain + gain.T)


def _cost_block(st: _Setting, m: ObserverMatrices, P: Array, tau3: float) -> Array:
    """Guaranteed cost: He(P N_r) + H^T H + S-procedure for phi <= 0 gives P >= the (robust) observability
    Gramian, so trace(B^T P B) bounds the output variance for white input of unit density."""
    eye = np.eye(3)
    PN = P @ (-m.K @ st.C + m.M @ st.J0)
    PM = P @ m.M
    X = PN + PN.T + st.H.T @ st.H
    block = np.block([[X + tau3 * st.beta**2 * eye, PM], [PM.T, -tau3 * eye]]) if st.beta > 0.0 else X
    return 0.5 * (block + block.T)


def _h2_input(st: _Setting, m: ObserverMatrices) -> Array:
    """[B_n S_n, M B_u S_w] (scaled): the inputs of Eq. 1 for unit white noise per frame sigma."""
    cols = [_pixel_input(st, m) @ st.S_n]
    if st.S_w is not None:
        cols.append(m.M @ st.Bu @ st.S_w)
    return np.hstack(cols)


def _h2_bound(st: _Setting, m: ObserverMatrices, P: Array) -> float:
    """sqrt(T tr(B^T P B) + tr(H E R E^T H^T)) in physical units: the RMS bound of an "h2" certificate."""
    B = _h2_input(st, m)
    s2 = (st.in_scale * st.out_scale) ** 2
    H = st.H * st.out_scale
    feed = float(np.trace(H @ m.E @ st.R @ m.E.T @ H.T))
    return math.sqrt(s2 * st.frame_period_s * float(np.trace(B.T @ P @ B)) + feed)


def _linear_rms(st: _Setting, m: ObserverMatrices) -> float:
    """Exact RMS of H e for the linear part (phi = 0), continuous form without the cross term (what the bound
    covers): sqrt(tr(H (S + E R E^T) H^T)), A S + S A^T + T B B^T = 0."""
    A = -m.K @ st.C + m.M @ st.J0
    B = _h2_input(st, m) * st.in_scale
    S = solve_continuous_lyapunov(A, st.frame_period_s * (B @ B.T))
    H = st.H * st.out_scale
    return math.sqrt(float(np.trace(H @ (S + m.E @ st.R @ m.E.T) @ H.T)))


def _generalised_min_eig(Q: Array, P: Array) -> float:
    """Smallest eigenvalue of the pencil (Q, P), P > 0 (by Cholesky; numpy only)."""
    L = np.linalg.cholesky(P)
    Li = np.linalg.inv(L)
    return float(np.linalg.eigvalsh(Li @ Q @ Li.T)[0])


def certified_error_rate(m: ObserverMatrices, P: ArrayLike, J0: ArrayLike, beta: float) -> float:
    """Largest alpha with He(P N_r) + 2 alpha P + tau beta^2 I + P M M^T P / tau <= 0 for some tau > 0 (numpy).

    The decay block's Schur complement; the best tau is found by golden section on log tau (the smallest
    generalised eigenvalue is concave in tau). N_r = -K C + M J0.
    """
    P = np.asarray(P, dtype=float)
    Nr = -m.K @ m.C + m.M @ np.asarray(J0, dtype=float)
    PN = P @ Nr
    base = -(PN + PN.T)
    if beta == 0.0:
        return 0.5 * _generalised_min_eig(base, P)
    PM = P @ m.M
    PMM = PM @ PM.T

    def rate(log_tau: float) -> float:
        tau = math.exp(log_tau)
        return 0.5 * _generalised_min_eig(base - tau * beta**2 * np.eye(3) - PMM / tau, P)

    scale = math.log(max(float(np.linalg.norm(PM, 2)), 1e-300) / beta)
    lo, hi = scale - 20.0, scale + 20.0
    phi = 0.5 * (math.sqrt(5.0) - 1.0)
    a, b = hi - phi * (hi - lo), lo + phi * (hi - lo)
    fa, fb = rate(a), rate(b)
    for _ in range(80):
        if fa < fb:
            lo, a, fa = a, b, fb
            b = lo + phi * (hi - lo)
            fb = rate(b)
        else:
            hi, b, fb = b, a, fa
            a = hi - phi * (hi - lo)
            fa = rate(a)
    return max(fa, fb)


# -- the convex inner problem (fixed Y) --------------------------------------------------------------------
class _InnerProblem:
    """For a fixed Y (E, M enter as parameters) and K free (P_K = P K) or fixed: the decay LMI and either
    min g s.t. the gain LMI ("hinf") or min trace Z s.t. the guaranteed-cost LMI and [[Z, (PB)^T], [PB, P]] >= 0
    ("h2")."""

    def __init__(self, st: _Setting, options: NoiseAwareOptions, objective: str, fixed_K: bool = False) -> None:
        n = 3
        beta = st.beta
        eye = np.eye(n)
        z = np.zeros
        self.st = st
        self.objective = objective
        self.fixed_K = fixed_K
        self.alpha = cp.Parameter(nonneg=True, name="alpha")
        self.M = cp.Parameter((n, n), name="M")
        self.MJ0 = cp.Parameter((n, n), name="MJ0")
        self.BnS = cp.Parameter((n, 2), name="BnS")  # (-M J0 E + M G) S_n
        self.ICES = cp.Parameter((2, 2), name="ICES")  # (I + C E) S_n
        self.MBwS = cp.Parameter((n, 6), name="MBwS") if st.S_w is not None else None
        self.P = cp.Variable((n, n), symmetric=True, name="P")
        if fixed_K:  # P K C and P K (I + C E) S_n as parameter products (DPP)
            self.K = np.zeros((n, 2))
            self.KC = cp.Parameter((n, n), name="KC")
            self.KICES = cp.Parameter((n, 2), name="KICES")
            PKC = self.P @ self.KC
            PB = self.P @ self.KICES + self.P @ self.BnS
        else:
            self.PK = cp.Variable((n, 2), name="P_K")
            PKC = self.PK @ st.C
            PB = self.PK @ self.ICES + self.P @ self.BnS
        PN = self.P @ self.MJ0 - PKC
        HePN = PN + PN.T
        PM = self.P @ self.M
        PW = self.P @ self.MBwS if self.MBwS is not None else None
        constraints = [self.P >> options.margin * eye]
        D11 = HePN + 2.0 * self.alpha * self.P
        self.tau1 = cp.Variable(nonneg=True, name="tau1") if beta > 0.0 else None
        self.tau2 = cp.Variable(nonneg=True, name="tau2") if beta > 0.0 else None
        decay = cp.bmat([[D11 + self.tau1 * beta**2 * eye, PM], [PM.T, -self.tau1 * eye]]) if beta > 0.0 else D11
        constraints.append(0.5 * (decay + decay.T) << -options.margin * np.eye(decay.shape[0]))
        m_in = 2 + (6 if st.S_w is not None else 0)
        self.k = n + (n if beta > 0.0 else 0) + m_in
        self.Ce = cp.Parameter((n, self.k), name="Ce")
        self.HCe = cp.Parameter((n, self.k), name="HCe")
        self.CeTCe = cp.Parameter((self.k, self.k), symmetric=True, name="CeTCe") if beta > 0.0 else None
        self.g = cp.Variable(nonneg=True, name="g")
        self.Z = cp.Variable((m_in, m_in), symmetric=True, name="Z")
        if objective == "hinf":
            row0: list = [HePN] + ([PM] if beta > 0.0 else []) + [PB] + ([PW] if PW is not None else [])
            blocks: list[list] = [row0]
            if beta > 0.0:
                blocks.append([PM.T, -self.tau2 * eye, z((n, 2))] + ([z((n, 6))] if PW is not None else []))
            blocks.append([PB.T] + ([z((2, n))] if beta > 0.0 else []) + [-self.g * np.eye(2)]
                          + ([z((2, 6))] if PW is not None else []))
            if PW is not None:
                blocks.append([PW.T] + ([z((6, n))] if beta > 0.0 else []) + [z((6, 2)), -self.g * np.eye(6)])
            Om = cp.bmat(blocks)
            if beta > 0.0:
                Om = Om + self.tau2 * self.CeTCe
            gain = cp.bmat([[Om, self.HCe.T], [self.HCe, -eye]])
            constraints.append(0.5 * (gain + gain.T) << -options.margin * np.eye(self.k + n))
            self.problem = cp.Problem(cp.Minimize(self.g), constraints)
        else:
            X = HePN + st.H.T @ st.H
            cost = cp.bmat([[X + self.tau2 * beta**2 * eye, PM], [PM.T, -self.tau2 * eye]]) if beta > 0.0 else X
            constraints.append(0.5 * (cost + cost.T) << -options.margin * np.eye(cost.shape[0]))
            PBall = cp.hstack([PB, PW]) if PW is not None else PB
            zblk = cp.bmat([[self.Z, PBall.T], [PBall, self.P]])
            constraints.append(0.5 * (zblk + zblk.T) >> 0)
            self.problem = cp.Problem(cp.Minimize(cp.trace(self.Z)), constraints)

    def set_structure(self, m: ObserverMatrices, alpha: float) -> None:
        st = self.st
        self.alpha.value = alpha
        self.M.value = m.M
        self.MJ0.value = m.M @ st.J0
        self.BnS.value = (-m.M @ st.J0 @ m.E + m.M @ st.Gy) @ st.S_n
        self.ICES.value = (np.eye(2) + st.C @ m.E) @ st.S_n
        if self.MBwS is not None:
            self.MBwS.value = m.M @ st.Bu @ st.S_w
        if self.fixed_K:
            self.K = m.K
            self.KC.value = m.K @ st.C
            self.KICES.value = m.K @ self.ICES.value
        Ce = np.zeros((3, self.k))
        Ce[:, :3] = np.eye(3)
        i = 6 if st.beta > 0.0 else 3
        Ce[:, i:i + 2] = -m.E @ st.S_n
        self.Ce.value = Ce
        self.HCe.value = st.H @ Ce
        if self.CeTCe is not None:
            self.CeTCe.value = st.beta**2 * (Ce.T @ Ce)

    def solve(self, solver: str) -> tuple[str, dict | None]:
        status, ok = solve_problem(self.problem, solver, self.P, scs_eps=1e-8, scs_max_iters=50_000)
        if not ok:
            return status, None
        P = 0.5 * (self.P.value + self.P.value.T)
        K = self.K.copy() if self.fixed_K else np.linalg.solve(P, self.PK.value)
        return str(status), {
            "P": P, "K": np.asarray(K), "g": float(self.g.value) if self.objective == "hinf" else math.nan,
            "tau1": float(self.tau1.value) if self.tau1 is not None else 0.0,
            "tau2": float(self.tau2.value) if self.tau2 is not None else 0.0,
        }


def _verify(st: _Setting, m: ObserverMatrices, sol: dict, alpha: float, noise: NoiseModel, objective: str,
            tol: float) -> tuple[NoiseAwareCheck, float]:
    """numpy check at the solver's point; returns the check and the certified number (gamma or RMS bound, in
    physical units; for "hinf" the smallest g the block allows at this P, by bisection)."""
    P, tau1, tau2 = sol["P"], sol["tau1"], sol["tau2"]
    d_max = float(np.linalg.eigvalsh(_decay_block(st, m, P, alpha, tau1))[-1])
    failures = []
    lin = LinearisedError(-m.K @ st.C + m.M @ st.J0, _pixel_input(st, m), m.M @ st.Bu, m.E, m.M,
                          st.H * st.out_scale)
    hinf = linear_hinf_norm(lin, noise)
    lin_rms = _linear_rms(st, m)
    if objective == "hinf":
        o_max = float(np.linalg.eigvalsh(_gain_block(st, m, P, tau2, sol["g"]))[-1])
        g_ok = sol["g"]
        if o_max < 0.0:  # tighten g in numpy: the block is monotone in g
            lo, hi = 0.0, g_ok
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                if np.linalg.eigvalsh(_gain_block(st, m, P, tau2, mid))[-1] < 0.0:
                    hi = mid
                else:
                    lo = mid
            g_ok = hi
        value = math.sqrt(g_ok) * st.in_scale * st.out_scale
        if hinf > value * (1.0 + 1e-6):
            failures.append(f"linear H-infinity norm {hinf:.4g} exceeds the certified gamma {value:.4g}")
        name = "gain"
    else:
        o_max = float(np.linalg.eigvalsh(_cost_block(st, m, P, tau2))[-1])
        value = _h2_bound(st, m, P)
        if lin_rms > value * (1.0 + 1e-6):
            failures.append(f"linear RMS error {lin_rms:.4g} m exceeds the certified bound {value:.4g}")
        name = "guaranteed-cost"
    p_min = float(np.linalg.eigvalsh(P)[0])
    e_max = float(np.max(np.linalg.eigvals(lin.A).real))
    res = check_identities(m)
    if not d_max < 0.0:
        failures.append(f"decay LMI not negative definite (largest eigenvalue {d_max:.3g})")
    if not o_max < 0.0:
        failures.append(f"{name} LMI not negative definite (largest eigenvalue {o_max:.3g})")
    if not p_min > 0.0:
        failures.append(f"P not positive definite (smallest eigenvalue {p_min:.3g})")
    if not e_max < -alpha + 1e-9 * max(1.0, alpha):
        failures.append(f"error dynamics -KC + M J0 slower than alpha (largest real part {e_max:.4g})")
    if res.md > tol:
        failures.append(f"M D = 0 fails (residual {res.md:.3g})")
    if res.nm_lc_ma > tol:
        failures.append(f"N M + L C - M A = 0 fails (residual {res.nm_lc_ma:.3g})")
    check = NoiseAwareCheck(d_max, o_max, p_min, e_max, res.md, res.nm_lc_ma, hinf, lin_rms, not failures,
                            tuple(failures))
    return check, value


def verify_design(design: NoiseAwareDesign, K: ArrayLike | None = None, tol: float | None = None) -> NoiseAwareCheck:
    """Re-check a design in numpy from its P, K, Y, multipliers and certified number (optionally with other
    gains K): both LMI blocks negative definite, P > 0, -K C + M J0 faster than alpha, Eq. 3-8/3-9, and the
    linear system's gain (or RMS) below the certified one."""
    if not design.feasible or design.matrices is None or design.P is None:
        raise ValueError("only a feasible design can be verified")
    o = design.options
    m0 = design.matrices
    st = _setting(m0.C, m0.D, design.point, o, design.beta)
    m = m0 if K is None else observer_matrices(m0.A, m0.C, m0.D, K, m0.Y)
    g = (design.gamma / (st.in_scale * st.out_scale)) ** 2 * (1.0 + 1e-9) if o.objective == "hinf" else math.nan
    sol = {"P": design.P, "tau1": design.tau_decay, "tau2": design.tau_objective, "g": g}
    check, value = _verify(st, m, sol, o.decay_rate, o.noise, o.objective, o.check_tol if tol is None else tol)
    if o.objective == "h2" and value > design.rms_bound_m * (1.0 + 1e-9):
        failures = (*check.failures, f"RMS bound {value:.4g} above the design's {design.rms_bound_m:.4g}")
        return replace(check, passed=False, failures=failures)
    return check


# -- the design --------------------------------------------------------------------------------------------
def _beta_for(options: NoiseAwareOptions, J0: Array) -> tuple[float, float | None]:
    required = remainder_bound(J0, options.region) if options.region is not None else None
    beta = options.beta if options.beta is not None else required
    assert beta is not None
    return float(beta), required


def _as_D(D: ArrayLike) -> Array:
    return np.asarray(D, dtype=float).reshape(3, -1)


class _Designer:
    """Inner problems for one (setting, options), solved for many Y; builds the result."""

    def __init__(self, C: Array, D: Array, point: OperatingPoint, options: NoiseAwareOptions, A: Array | None,
                 fixed_K: bool = False) -> None:
        self.C, self.D, self.point, self.options = C, D, point, options
        self.J0 = point.jacobian
        self.A = self.J0 if A is None else np.asarray(A, dtype=float)
        self.beta, self.beta_required = _beta_for(options, self.J0)
        self.st = _setting(C, D, point, options, self.beta)
        # SCS (first order) stops within about 1e-7 of the constraints: it gets a wider margin than Clarabel
        self.problems = {s: _InnerProblem(self.st, replace(options, margin=max(options.margin, 1e-4)) if s == "SCS"
                                          else options, options.objective, fixed_K) for s in options.solvers}
        self.searched: list[tuple[float, float]] = []
        self.attempts: list[str] = []

    def evaluate(self, Y: Array, K: Array | None = None) -> tuple[float, dict | None]:
        """The certified objective (inf if infeasible or unchecked) and the accepted solution for this Y."""
        o = self.options
        m0 = observer_matrices(self.J0, self.C, self.D, np.zeros((3, 2)) if K is None else K, Y)
        for solver, prob in self.problems.items():
            prob.set_structure(m0, o.decay_rate)
            status, sol = prob.solve(solver)
            if sol is None:
                self.attempts.append(f"{solver}: {status}")
                if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
                    break  # (nearly) certified infeasible: the next solver would only take longer to agree
                continue
            m = observer_matrices(self.J0, self.C, self.D, sol["K"], Y)
            check, value = _verify(self.st, m, sol, o.decay_rate, o.noise, o.objective, o.check_tol)
            if not check.passed:
                self.attempts.append(f"{solver}: {status} but check failed ({'; '.join(check.failures)})")
                continue
            sol.update(solver=solver, check=check, value=value, Y=Y, status=status)
            self.attempts.append(f"{solver}: {status}, check passed")
            return value, sol
        return math.inf, None

    def _gamma_of(self, m: ObserverMatrices) -> float:
        """gamma certified for fixed gains (for an "h2" design). An "h2" optimum usually sits on the decay
        constraint's boundary, where the fixed-gain problem is marginal: alpha is relaxed by up to 1 % if needed
        (gamma hardly depends on it)."""
        opts = replace(self.options, objective="hinf")
        prob = _InnerProblem(self.st, opts, "hinf", fixed_K=True)
        for factor in (1.0, 0.999, 0.99):
            alpha = opts.decay_rate * factor
            prob.set_structure(m, alpha)
            _, sol = prob.solve("CLARABEL")
            if sol is None:
                continue
            check, value = _verify(self.st, m, sol, alpha, opts.noise, "hinf", opts.check_tol)
            if check.passed:
                return value
        return math.inf

    def result(self, best: dict | None, start: float, reason_if_none: str) -> NoiseAwareDesign:
        o = self.options
        covers = None if self.beta_required is None else bool(self.beta >= self.beta_required)
        common = dict(beta_required=self.beta_required, covers_region=covers, searched=tuple(self.searched),
                      attempts=tuple(self.attempts))
        if best is None:
            return NoiseAwareDesign(False, reason_if_none, o, self.point, self.beta,
                                    solve_time_s=time.perf_counter() - start, **common)
        m = observer_matrices(self.A, self.C, self.D, best["K"], best["Y"])
        m_real = observer_matrices(self.J0, self.C, self.D, best["K"], best["Y"])
        rate = certified_error_rate(m, best["P"], self.J0, self.beta)
        depth_rate = -float((m.M @ self.J0)[2, 2])
        U = free_directions(self.C, self.D)
        y32 = float((best["Y"] @ U)[2, 0]) if U.shape[1] else math.nan
        if o.objective == "hinf":
            gamma, rms_bound = best["value"], math.nan
        else:
            gamma, rms_bound = self._gamma_of(m_real), best["value"]
        cov = noise_covariance(best["K"], best["Y"], self.D, self.point, o.noise, self.C)
        reason = "feasible"
        if covers is False:
            reason = (f"feasible, but beta = {self.beta:.4g} is below the remainder bound {self.beta_required:.4g} "
                      "of the region: the certificate holds only where ||df/dx - J0|| <= beta")
        return NoiseAwareDesign(
            True, reason, o, self.point, self.beta, best["K"], best["Y"], best["P"], m, gamma, rms_bound,
            tuple(float(v) for v in cov.rms_position_m), rate, depth_rate, y32,  # type: ignore[arg-type]
            best["tau1"], best["tau2"], best["check"], solver=best["solver"],
            solve_time_s=time.perf_counter() - start, **common,
        )


def design_noise_aware(D: ArrayLike, point: OperatingPoint, options: NoiseAwareOptions, C: ArrayLike = C_IMAGE,
                       A: ArrayLike | None = None, y32_candidates: tuple[float, ...] = ()) -> NoiseAwareDesign:
    """Minimise gamma ("hinf") or the RMS bound ("h2") subject to the decay rate ``options.decay_rate`` of the
    real error dynamics (Eq. 1), over K (convex) and Y32 (bounded search).

    ``A`` is only the observer's design matrix for the returned N and L (default J0; any A gives the same error
    dynamics for the same K, Y: A cancels). ``y32_candidates``: extra values of Y32 to try (``pareto_front``).
    """
    start = time.perf_counter()
    C = np.asarray(C, dtype=float)
    D = _as_D(D)
    des = _Designer(C, D, point, options, None if A is None else np.asarray(A, dtype=float))
    U = free_directions(C, D)
    if options.y_free is not None or U.shape[1] == 0:
        Yfree = np.asarray(options.y_free if options.y_free is not None else np.zeros(0), dtype=float)
        Y = Yfree.reshape(3, U.shape[1]) @ U.T if U.shape[1] else np.zeros((3, C.shape[0]))
        _, sol = des.evaluate(Y)
        return des.result(sol, start, f"LMIs infeasible at decay rate {options.decay_rate:g} for the given Y "
                                      f"({'; '.join(des.attempts)})")
    _, p = parallax_rate(C, D, des.J0)
    if abs(p) < 1e-12:
        return des.result(None, start, "no parallax: the camera velocity along the free direction of Y is zero, so "
                                       "the depth is unobservable through the measured image coordinate")
    sign = 1.0 if p > 0 else -1.0
    cache: dict[float, tuple[float, dict | None]] = {}

    def at(log_c: float) -> float:
        key = round(log_c, 12)
        if key not in cache:
            c = sign * math.exp(log_c)
            cache[key] = des.evaluate(thesis_structure_Y(C, D, c))
            des.searched.append((c, cache[key][0]))
        return cache[key][0]

    lo, hi = (math.log(v) for v in options.y32_range)
    grid = list(np.linspace(lo, hi, options.search_points))
    grid += [math.log(abs(c)) for c in y32_candidates if c != 0.0]
    grid = sorted(set(grid))
    values = [at(v) for v in grid]
    i_best = int(np.argmin(values))
    if math.isfinite(values[i_best]) and options.refine_iterations > 0:
        # the usual shape: infeasible below the Y32 that gives the decay rate, then rising (or flat). Find that
        # boundary by bisection, then golden-section between it and the next grid point.
        a = grid[max(i_best - 1, 0)]
        b = grid[min(i_best + 1, len(grid) - 1)]
        if i_best > 0 and not math.isfinite(values[i_best - 1]):
            bad, good = grid[i_best - 1], grid[i_best]
            for _ in range(options.refine_iterations):
                mid = 0.5 * (bad + good)
                bad, good = (bad, mid) if math.isfinite(at(mid)) else (mid, good)
            a = good
        phi = 0.5 * (math.sqrt(5.0) - 1.0)
        x1, x2 = b - phi * (b - a), a + phi * (b - a)
        f1, f2 = at(x1), at(x2)
        for _ in range(options.refine_iterations):
            if f1 <= f2:
                b, x2, f2 = x2, x1, f1
                x1 = b - phi * (b - a)
                f1 = at(x1)
            else:
                a, x1, f1 = x1, x2, f2
                x2 = a + phi * (b - a)
                f2 = at(x2)
    sol = cache[min(cache, key=lambda k: cache[k][0])][1]
    reason = (f"LMIs infeasible at decay rate {options.decay_rate:g} 1/s for every |Y32| in {options.y32_range} "
              f"(parallax velocity {abs(p):.4g} m/s, beta = {des.beta:.4g}): the depth rate is about |Y32| * "
              f"{abs(p):.4g} - beta * sqrt(1 + Y32^2), so alpha needs beta < {abs(p):.4g}")
    des.searched.sort()
    return des.result(sol, start, reason)


def evaluate_gains(K: ArrayLike, Y: ArrayLike, D: ArrayLike, point: OperatingPoint, options: NoiseAwareOptions,
                   C: ArrayLike = C_IMAGE, A: ArrayLike | None = None) -> NoiseAwareDesign:
    """The certificate of given gains (e.g. lmi_design's or the thesis's) at ``options.decay_rate``: gamma
    ("hinf") or the RMS bound ("h2"), with P and the multipliers found for these K, Y."""
    start = time.perf_counter()
    C = np.asarray(C, dtype=float)
    D = _as_D(D)
    des = _Designer(C, D, point, options, None if A is None else np.asarray(A, dtype=float), fixed_K=True)
    _, sol = des.evaluate(np.asarray(Y, dtype=float), np.asarray(K, dtype=float))
    return des.result(sol, start, f"no certificate at decay rate {options.decay_rate:g} 1/s and beta = {des.beta:.4g} "
                                  f"for these gains ({'; '.join(des.attempts)})")


def max_certified_error_rate(K: ArrayLike, Y: ArrayLike, D: ArrayLike, point: OperatingPoint, beta: float,
                             C: ArrayLike = C_IMAGE, rel_tol: float = 1e-3) -> float:
    """Largest alpha for which some P certifies the decay LMI for fixed gains (bisection; 0.0 if none)."""
    C = np.asarray(C, dtype=float)
    D = _as_D(D)
    J0 = point.jacobian
    m = observer_matrices(J0, C, D, K, Y)
    Nr = m.N
    hi = -float(np.max(np.linalg.eigvals(Nr).real))
    if hi <= 0.0:
        return 0.0
    P = cp.Variable((3, 3), symmetric=True)
    alpha = cp.Parameter(nonneg=True)
    PN = P @ Nr
    D11 = PN + PN.T + 2.0 * alpha * P
    eye = np.eye(3)
    cons = [P >> eye]
    if beta > 0.0:
        tau = cp.Variable(nonneg=True)
        blk = cp.bmat([[D11 + tau * beta**2 * eye, P @ m.M], [(P @ m.M).T, -tau * eye]])
    else:
        blk = D11
    cons.append(0.5 * (blk + blk.T) << -1e-9 * np.eye(blk.shape[0]))
    prob = cp.Problem(cp.Minimize(0), cons)

    def feasible(a: float) -> bool:
        alpha.value = a
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                prob.solve(solver="CLARABEL")
        except cp.error.SolverError:
            return False
        if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or P.value is None:
            return False
        Pv = 0.5 * (P.value + P.value.T)
        return certified_error_rate(m, Pv, J0, beta) >= a * (1.0 - 1e-9)

    lo = 0.0
    if not feasible(0.0):
        return 0.0
    while hi - lo > rel_tol * max(hi, 1e-12):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if feasible(mid) else (lo, mid)
    return lo


# -- the trade-off ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ParetoPoint:
    """One design of the sweep: required alpha, the objective (gamma or RMS bound), Y32, the certified alpha,
    the depth rate and the RMS position noise of ``noise_covariance`` (m)."""

    decay_rate: float
    value: float
    y32: float
    certified_error_rate: float
    depth_rate: float
    rms_position_m: tuple[float, float, float]
    design: NoiseAwareDesign
    dominated: bool = False


@dataclass(frozen=True)
class ParetoFront:
    points: tuple[ParetoPoint, ...]
    infeasible_rates: tuple[float, ...]
    objective: str

    @property
    def front(self) -> tuple[ParetoPoint, ...]:
        """The non-dominated points, by increasing decay rate."""
        return tuple(p for p in self.points if not p.dominated)


def pareto_front(D: ArrayLike, point: OperatingPoint, options: NoiseAwareOptions, decay_rates: ArrayLike,
                 C: ArrayLike = C_IMAGE, A: ArrayLike | None = None) -> ParetoFront:
    """The minimal objective (``options.objective``) for each required decay rate: convergence against noise.

    The rates are designed from the fastest down, each search also trying the Y32 found for the faster ones,
    so that (the constraint set growing as alpha falls) the objective is non-increasing as alpha falls, up to
    solver tolerance.
    """
    rates = sorted({float(a) for a in np.asarray(decay_rates, dtype=float).ravel()}, reverse=True)
    found: list[float] = []
    points: list[ParetoPoint] = []
    infeasible: list[float] = []
    for alpha in rates:
        design = design_noise_aware(D, point, replace(options, decay_rate=alpha), C, A, y32_candidates=tuple(found))
        if not design.feasible:
            infeasible.append(alpha)
            continue
        found.append(design.y32)
        points.append(ParetoPoint(alpha, design.objective_value, design.y32, design.certified_error_rate,
                                  design.depth_rate, design.rms_position_m, design))
    points.sort(key=lambda p: p.decay_rate)
    marked = [replace(p, dominated=any(q is not p and q.decay_rate >= p.decay_rate and q.value < p.value * (1 - 1e-9)
                                       for q in points)) for p in points]
    return ParetoFront(tuple(marked), tuple(sorted(infeasible)), options.objective)
