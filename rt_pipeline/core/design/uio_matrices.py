"""Unknown input observer matrices and their structural conditions (Jang 2012, Sections 3.2 and 3.4).

From the design matrices ``A`` (3x3), ``C`` (2x3), ``D`` (3 x nd) and the gains ``K``, ``Y`` (3x2), Eq. 3-6
gives::

    E = -D (CD)^+ + Y (I - (CD)(CD)^+)
    M = I + E C
    N = M A - K C
    L = K (I + C E) - M A E

and the observer of Eq. 3-5 is exact (its error obeys Eq. 3-11) when ``M D = 0`` (Eq. 3-9) and
``N M + L C - M A = 0`` (Eq. 3-8). Both hold by construction; ``check_identities`` measures them.

The trap in the thesis's A (docs/ARCHITECTURE.md): the error dynamics are ``e' = -K C e + M (f(x_hat) - f(x))``:
``A`` cancels, so the depth converges at the rate the true velocities give (about ``Y32 * v_cy`` for D = e1),
whatever ``A`` the design assumed. Pure numpy; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rt_pipeline.core.model.perspective import f_jacobian

Array = NDArray[np.float64]

#: Output matrix of Eq. 3-1 for every experiment: the two normalised image coordinates are measured.
C_IMAGE = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class ObserverMatrices:
    """The matrices of Eq. 3-5/3-6, computed once from (A, C, D, K, Y)."""

    A: Array
    C: Array
    D: Array
    K: Array
    Y: Array
    E: Array
    M: Array
    N: Array
    L: Array


@dataclass(frozen=True)
class IdentityResiduals:
    """Max-abs residuals of Eq. 3-9 (M D = 0) and Eq. 3-8 (N M + L C - M A = 0)."""

    md: float
    nm_lc_ma: float

    def ok(self, tol: float = 1e-12) -> bool:
        return self.md <= tol and self.nm_lc_ma <= tol


def _as_matrix(name: str, value: ArrayLike, shape: tuple[int, int | None]) -> Array:
    m = np.asarray(value, dtype=float)
    if m.ndim == 1 and shape[1] in (1, None):
        m = m.reshape(-1, 1)
    rows, cols = shape
    if m.ndim != 2 or m.shape[0] != rows or (cols is not None and m.shape[1] != cols):
        want = f"({rows}, {cols if cols is not None else 'nd'})"
        raise ValueError(f"{name} must have shape {want}, got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{name} has a non-finite entry")
    return m


def separation_matrices(C: ArrayLike, D: ArrayLike) -> tuple[Array, Array]:
    """F = -D (CD)^+ and G = I - (CD)(CD)^+ of Section 3.6, so that E = F + Y G (Eq. 3-6)."""
    C = np.asarray(C, dtype=float)
    D = np.asarray(D, dtype=float)
    CD = C @ D
    CD_pinv = np.linalg.pinv(CD)
    return -D @ CD_pinv, np.eye(C.shape[0]) - CD @ CD_pinv


def free_directions(C: ArrayLike, D: ArrayLike) -> Array:
    """U (p x r): an orthonormal basis of the range of G = I - (CD)(CD)^+, so that Y G = (Y U) U^T (Eq. 3-6: the
    part of Y that acts). Each column is signed so that its largest entry is positive (for D = e1, U = e2)."""
    _, G = separation_matrices(C, D)
    w, V = np.linalg.eigh(0.5 * (G + G.T))
    U = V[:, w > 0.5]
    for j in range(U.shape[1]):
        if U[np.argmax(np.abs(U[:, j])), j] < 0:
            U[:, j] = -U[:, j]
    return U


def observer_matrices(A: ArrayLike, C: ArrayLike, D: ArrayLike, K: ArrayLike, Y: ArrayLike) -> ObserverMatrices:
    """E, M, N, L of Eq. 3-6 from the design matrices and gains."""
    A = _as_matrix("A", A, (3, 3))
    C = _as_matrix("C", C, (2, 3))
    D = _as_matrix("D", D, (3, None))
    K = _as_matrix("K", K, (3, 2))
    Y = _as_matrix("Y", Y, (3, 2))
    F, G = separation_matrices(C, D)
    E = F + Y @ G
    M = np.eye(3) + E @ C
    N = M @ A - K @ C
    L = K @ (np.eye(2) + C @ E) - M @ A @ E
    return ObserverMatrices(A=A, C=C, D=D, K=K, Y=Y, E=E, M=M, N=N, L=L)


def check_identities(m: ObserverMatrices) -> IdentityResiduals:
    """Residuals of M D = 0 (Eq. 3-9) and N M + L C - M A = 0 (Eq. 3-8)."""
    md = float(np.max(np.abs(m.M @ m.D)))
    nm = float(np.max(np.abs(m.N @ m.M + m.L @ m.C - m.M @ m.A)))
    return IdentityResiduals(md=md, nm_lc_ma=nm)


def is_hurwitz(N: ArrayLike, margin: float = 0.0) -> bool:
    """True when every eigenvalue of N has real part < -margin."""
    return bool(np.max(np.linalg.eigvals(np.asarray(N, dtype=float)).real) < -margin)


@dataclass(frozen=True)
class RankCheck:
    """Outcome of the rank conditions of Section 3.4 (rank(CD) = rank(D), Eq. 3-21)."""

    ok: bool
    condition: str
    detail: str


def _rank(m: Array, rtol: float = 1e-9) -> int:
    s = np.linalg.svd(m, compute_uv=False)
    return int(np.sum(s > rtol * max(1.0, s[0] if s.size else 0.0)))


def invariant_zeros(A: ArrayLike, C: ArrayLike, D: ArrayLike, rtol: float = 1e-9) -> Array:
    """Values s at which the Rosenbrock matrix [[sI - A, D], [C, 0]] of Eq. 3-21 loses column rank.

    The pencil is tall ((n+p) x (n+nd)); its zeros are among the generalised eigenvalues of a random square
    compression W R(s), and each candidate is confirmed on the full matrix by its smallest singular value.
    If the pencil is rank-deficient for every s, returns [nan].
    """
    A = np.asarray(A, dtype=float)
    C = np.asarray(C, dtype=float)
    D = np.asarray(D, dtype=float).reshape(A.shape[0], -1)
    n, p, nd = A.shape[0], C.shape[0], D.shape[1]
    A0 = np.block([[A, -D], [-C, np.zeros((p, nd))]])
    E0 = np.block([[np.eye(n), np.zeros((n, nd))], [np.zeros((p, n)), np.zeros((p, nd))]])
    scale = max(1.0, float(np.linalg.norm(A0)))

    def smallest_sv(s: complex) -> float:
        return float(np.linalg.svd(s * E0 - A0, compute_uv=False)[-1])

    probe = 0.7371 + 0.3119j  # the normal rank, checked at a point no design matrix is likely to hit
    if smallest_sv(probe * scale) <= rtol * scale:
        return np.array([np.nan])
    import scipy.linalg  # lazy: a quarter of a second to import, for a design check alone

    rng = np.random.default_rng(12345)
    W = rng.standard_normal((n + nd, n + p))
    alpha, beta = scipy.linalg.eigvals(W @ A0, W @ E0, homogeneous_eigvals=True)
    finite = np.abs(beta) > 1e-9 * np.abs(alpha)
    candidates = alpha[finite] / beta[finite]
    zeros = [s for s in candidates if abs(s) < 1e8 * scale and smallest_sv(s) <= 1e-7 * scale]
    return np.array(zeros, dtype=complex)


def check_rank_conditions(A: ArrayLike, C: ArrayLike, D: ArrayLike) -> RankCheck:
    """rank(CD) = rank(D) = nd, and Eq. 3-21: rank [[sI - A, D], [C, 0]] = n + nd for every complex s."""
    A = np.asarray(A, dtype=float)
    C = np.asarray(C, dtype=float)
    D = np.asarray(D, dtype=float).reshape(A.shape[0], -1)
    n, nd = A.shape[0], D.shape[1]
    rank_d, rank_cd = _rank(D), _rank(C @ D)
    if rank_d != nd:
        return RankCheck(False, "rank(D) = nd", f"rank(D) = {rank_d}, D has {nd} columns (D must be full column rank)")
    if rank_cd != rank_d:
        return RankCheck(False, "rank(CD) = rank(D)", f"rank(CD) = {rank_cd} but rank(D) = {rank_d}")
    zeros = invariant_zeros(A, C, D)
    if zeros.size and np.isnan(zeros[0]):
        return RankCheck(False, "Eq. 3-21", f"rank [[sI - A, D], [C, 0]] < {n + nd} for every s")
    if zeros.size:
        listed = ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" for z in zeros)
        return RankCheck(
            False,
            "Eq. 3-21",
            f"rank [[sI - A, D], [C, 0]] < {n + nd} at s = {listed} (the pair (MA, C) is not observable)",
        )
    return RankCheck(True, "rank conditions", f"rank(CD) = rank(D) = {nd}; Eq. 3-21 holds for every s")


def nominal_A(v_c: ArrayLike, omega: ArrayLike) -> Array:
    """A = [[0, wz, -vcx], [-wz, 0, -vcy], [0, 0, 0]] (Chapter 6), the linearisation of f + g at x3 -> 0.

    Built from the experiment's nominal camera velocities, this A makes the LMI's N = MA - KC match the real
    error dynamics, in which A cancels (module docstring).
    """
    vx, vy, _ = np.asarray(v_c, dtype=float)
    _, _, wz = np.asarray(omega, dtype=float)
    return np.array([[0.0, wz, -vx], [-wz, 0.0, -vy], [0.0, 0.0, 0.0]])


def omega_jacobian(y: ArrayLike, u: ArrayLike) -> Array:
    """d g / d y (3x2) of g = [Omega1, Omega2, 0] (Eq. 2-12): how measurement noise enters through g."""
    x1, x2 = np.asarray(y, dtype=float)[:2]
    wx, wy, wz = np.asarray(u, dtype=float)[3:]
    return np.array([[x2 * wx - 2.0 * x1 * wy, x1 * wx + wz], [-x2 * wy - wz, 2.0 * x2 * wx - x1 * wy], [0.0, 0.0]])


@dataclass(frozen=True)
class NoiseResponse:
    """What the observer does near an operating point (x, u), from its linearisation.

    ``error_rates``: eigenvalues of the real error dynamics -K C + M df/dx (A cancels),
    to set beside eig(N), the rates the design assumed. ``immediate`` and ``steady``: the change of x_hat per
    pixel of measurement error in u (column 0) and v (column 1), at once (x_hat = z - E y) and after the
    observer has settled on a constant error. ``depth_*_m``: the same in metres of depth at the point.
    """

    error_rates: Array
    immediate: Array
    steady: Array
    depth_immediate_m: Array
    depth_steady_m: Array


def noise_response(m: ObserverMatrices, x: ArrayLike, u: ArrayLike, K_c: ArrayLike) -> NoiseResponse:
    """Linearised response of x_hat to a measurement error n (y = C x + n), per pixel, at (x, u).

    With zeta = z - M x: zeta' = (N + M (J - A)) zeta + (L - M (J - A) E + M G) n and e = zeta - E n, where
    J = df/dx and G = dg/dy; the steady response is -(N + M (J - A))^-1 (L - M (J - A) E + M G) - E.
    """
    x = np.asarray(x, dtype=float)
    J = f_jacobian(x, u)
    G = omega_jacobian(x[:2], u)
    A_cl = m.N + m.M @ (J - m.A)
    B_n = m.L - m.M @ (J - m.A) @ m.E + m.M @ G
    K_c = np.asarray(K_c, dtype=float)
    per_px = np.diag([1.0 / K_c[0, 0], 1.0 / K_c[1, 1]])
    immediate = -m.E @ per_px
    try:
        steady = (-np.linalg.solve(A_cl, B_n) - m.E) @ per_px
    except np.linalg.LinAlgError:
        steady = np.full((3, 2), np.inf)
    x3 = x[2]
    return NoiseResponse(
        error_rates=np.linalg.eigvals(A_cl),
        immediate=immediate,
        steady=steady,
        depth_immediate_m=np.abs(immediate[2]) / x3**2,
        depth_steady_m=np.abs(steady[2]) / x3**2,
    )
