"""Observer gain design by the LMI of Eq. 3-23 (Jang 2012, Section 3.6), and its independent check.

Decision variables ``P = P^T > 0``, ``P_K = P K`` and ``P_Y = P Y``. With ``F = -D (CD)^+`` and
``G = I - (CD)(CD)^+`` (so that ``E = F + Y G``, Eq. 3-6)::

    X12 = P M      = P (I + F C) + P_Y G C
    P N            = P (I + F C) A + P_Y G C A - P_K C
    X11 = (P N) + (P N)^T + 2 I            (Theorem 3.1; 3 I for the UUB variant of Theorem 3.2)
          [ X11      beta X12 ]
          [ beta X12^T   -I   ]  < 0       (Eq. 3-23), the Schur complement of Eq. 3-7.

Strict inequalities are imposed with margins: the LMI <= -margin I and P >= p_min I. An optional decay rate
``alpha`` adds ``2 alpha P`` to X11 (alpha = 0 is the thesis's LMI exactly) and certifies V' <= -2 alpha V.
The problem is a pure feasibility problem, as in the thesis (CVX); an interior-point solver returns a point
near the analytic centre of the feasible set, which gives gains of the same structure as the thesis's.
Clarabel is tried first and SCS second; every returned solution is re-checked in numpy (eigenvalues of the LMI
matrix, P > 0, N Hurwitz, M D = 0, N M + L C - M A = 0) before it is accepted.

Why beta is usually given, not derived: the LMI asks the H-infinity gain from the Lipschitz remainder to the
error to stay below 1/(sqrt(2) beta); with D = e1 the depth mode has gain >= 1/|v_cy|, so it is feasible only
for beta below about |v_cy| / sqrt(2), while beta = sqrt(gamma1^2 + gamma2^2) with gamma2 = ||A|| >= |v_cy|.
For every thesis set the derived beta is infeasible; ``max_feasible_beta`` says how far off it is.
"""

from __future__ import annotations

import itertools
import time
import warnings
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    import cvxpy as cp

from rt_pipeline.core.design.uio_matrices import (
    C_IMAGE,
    ObserverMatrices,
    RankCheck,
    check_identities,
    check_rank_conditions,
    observer_matrices,
    separation_matrices,
)
from rt_pipeline.core.model.perspective import f_jacobian

Array = NDArray[np.float64]

SOLVERS = ("CLARABEL", "SCS")


@dataclass(frozen=True)
class DesignOptions:
    """Options of the gain design. beta: the constant of Eq. 3-23; uub: use X11 + I (Theorem 3.2)."""

    beta: float
    uub: bool = False
    decay_rate: float = 0.0
    margin: float = 1e-6
    p_min: float = 1e-6
    solvers: tuple[str, ...] = SOLVERS
    check_tol: float = 1e-9

    def __post_init__(self) -> None:
        for name in ("beta", "decay_rate", "margin", "p_min"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        unknown = [s for s in self.solvers if s not in SOLVERS]
        if unknown or not self.solvers:
            raise ValueError(f"solvers must be a non-empty subset of {SOLVERS}, got {self.solvers}")


@dataclass(frozen=True)
class DesignCheck:
    """Independent numpy check of a solution (all must hold for a design to be returned as feasible)."""

    lmi_max_eig: float
    p_min_eig: float
    n_max_real_eig: float
    md_residual: float
    identity_residual: float
    passed: bool
    failures: tuple[str, ...]


@dataclass(frozen=True)
class GainDesign:
    """Result of ``design_gains``. When ``feasible`` is False, ``reason`` names the condition that failed."""

    feasible: bool
    reason: str
    options: DesignOptions
    A: Array
    C: Array
    D: Array
    solver: str = ""
    K: Array | None = None
    Y: Array | None = None
    P: Array | None = None
    matrices: ObserverMatrices | None = None
    check: DesignCheck | None = None
    solve_time_s: float = 0.0
    rank_check: RankCheck | None = None
    attempts: tuple[str, ...] = field(default=())

    @property
    def eig_N(self) -> Array:
        assert self.matrices is not None
        return np.linalg.eigvals(self.matrices.N)

    @property
    def certified_decay_rate(self) -> float:
        """The largest xi with Q + xi P <= 0, so that V' <= e^T Q e <= -xi V (the rate behind Eq. 3-17).

        It is the smallest generalised eigenvalue of (-Q, P); the thesis's -lambda_max(Q) / lambda_min(P)
        over-states it whenever P is not a multiple of I.
        """
        assert self.matrices is not None and self.P is not None
        import scipy.linalg  # lazy: a quarter of a second to import

        Q = lyapunov_q(self.matrices, self.P, self.options.beta, self.options.uub)
        return float(scipy.linalg.eigh(-Q, self.P, eigvals_only=True)[0])


def lmi_block(m: ObserverMatrices, P: ArrayLike, beta: float, uub: bool = False, decay_rate: float = 0.0) -> Array:
    """The 6x6 matrix of Eq. 3-23 evaluated at (P, K, Y), symmetric by construction."""
    P = np.asarray(P, dtype=float)
    PN = P @ m.N
    X11 = PN + PN.T + (3.0 if uub else 2.0) * np.eye(3) + 2.0 * decay_rate * P
    X12 = P @ m.M
    return np.block([[X11, beta * X12], [beta * X12.T, -np.eye(3)]])


def lyapunov_q(m: ObserverMatrices, P: ArrayLike, beta: float, uub: bool = False) -> Array:
    """Q of Eq. 3-7 (plus I for the UUB variant): N^T P + P N + beta^2 P M M^T P + (2 or 3) I."""
    P = np.asarray(P, dtype=float)
    PN = P @ m.N
    PM = P @ m.M
    return PN + PN.T + beta**2 * PM @ PM.T + (3.0 if uub else 2.0) * np.eye(3)


def verify_solution(
    m: ObserverMatrices, P: ArrayLike, options: DesignOptions, tol: float | None = None
) -> DesignCheck:
    """Check a candidate (P, K, Y) in numpy, independently of the solver's own report."""
    tol = options.check_tol if tol is None else tol
    P = np.asarray(P, dtype=float)
    lmi = lmi_block(m, P, options.beta, options.uub, options.decay_rate)
    lmi_max = float(np.linalg.eigvalsh(0.5 * (lmi + lmi.T))[-1])
    p_min = float(np.linalg.eigvalsh(0.5 * (P + P.T))[0])
    n_max = float(np.max(np.linalg.eigvals(m.N).real))
    res = check_identities(m)
    failures = []
    if not lmi_max < 0.0:
        failures.append(f"LMI of Eq. 3-23 not negative definite (largest eigenvalue {lmi_max:.3g})")
    if not p_min > 0.0:
        failures.append(f"P not positive definite (smallest eigenvalue {p_min:.3g})")
    if not n_max < 0.0:
        failures.append(f"N not Hurwitz (largest real part {n_max:.3g})")
    if res.md > tol:
        failures.append(f"M D = 0 fails (residual {res.md:.3g})")
    if res.nm_lc_ma > tol:
        failures.append(f"N M + L C - M A = 0 fails (residual {res.nm_lc_ma:.3g})")
    return DesignCheck(lmi_max, p_min, n_max, res.md, res.nm_lc_ma, not failures, tuple(failures))


class _LmiProblem:
    """The cvxpy problem of Eq. 3-23, built once; beta is a parameter so that bisection re-solves quickly."""

    def __init__(self, A: Array, C: Array, D: Array, options: DesignOptions, p_min: float | None = None) -> None:
        import cvxpy as cp  # lazy: a second to import, and a cached design solves nothing
        n = A.shape[0]
        F, G = separation_matrices(C, D)
        I_FC = np.eye(n) + F @ C
        self.P = cp.Variable((n, n), symmetric=True, name="P")
        self.PK = cp.Variable((n, C.shape[0]), name="P_K")
        self.PY = cp.Variable((n, C.shape[0]), name="P_Y")
        self.beta = cp.Parameter(nonneg=True, name="beta", value=options.beta)
        PM = self.P @ I_FC + self.PY @ G @ C
        PN = self.P @ I_FC @ A + self.PY @ G @ C @ A - self.PK @ C
        identity_weight = 3.0 if options.uub else 2.0
        X11 = PN + PN.T + identity_weight * np.eye(n) + 2.0 * options.decay_rate * self.P
        X12 = self.beta * PM
        # X11 is symmetric by construction; cvxpy needs to see it, so the block is written out in full.
        block = cp.bmat([[X11, X12], [X12.T, -np.eye(n)]])
        block = 0.5 * (block + block.T)
        constraints = [
            self.P >> (options.p_min if p_min is None else p_min) * np.eye(n),
            block << -options.margin * np.eye(2 * n),
        ]
        self.problem = cp.Problem(cp.Minimize(0), constraints)

    def solve(self, solver: str) -> tuple[str, Array | None, Array | None, Array | None]:
        status, ok = solve_problem(self.problem, solver, self.P)
        if not ok:
            return status, None, None, None
        P = 0.5 * (self.P.value + self.P.value.T)
        return str(status), P, np.linalg.solve(P, self.PK.value), np.linalg.solve(P, self.PY.value)


def solve_problem(problem: cp.Problem, solver: str, P: cp.Variable, scs_eps: float = 1e-9,
                  scs_max_iters: int = 200_000) -> tuple[str, bool]:
    """Solve an LMI feasibility problem with one solver: (status text, whether P has a usable value).

    SCS gets a tight tolerance; cvxpy's "solution may be inaccurate" warning is silenced because every
    solution is checked again in numpy by its caller."""
    import cvxpy as cp  # lazy: a second to import, and a cached design solves nothing
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            if solver == "SCS":
                problem.solve(solver=solver, eps=scs_eps, max_iters=scs_max_iters)
            else:
                problem.solve(solver=solver)
    except cp.error.SolverError as exc:
        return f"solver error: {exc}", False
    status = problem.status
    return str(status), status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and P.value is not None


def _problem_for(A: Array, C: Array, D: Array, options: DesignOptions, solver: str) -> _LmiProblem:
    """SCS, a first-order solver, stops within its tolerance at the degenerate edge P -> 0 where any gains
    pass; it gets the normalisation P >= I, which keeps it on well-scaled solutions. Clarabel (interior point)
    lands near the analytic centre and needs only the margin."""
    return _LmiProblem(A, C, D, options, p_min=max(options.p_min, 1.0) if solver == "SCS" else None)


def design_gains(
    A: ArrayLike, D: ArrayLike, options: DesignOptions, C: ArrayLike = C_IMAGE, check_rank: bool = True
) -> GainDesign:
    """Solve Eq. 3-23 for K and Y; return a checked design or the reason there is none."""
    A = np.asarray(A, dtype=float)
    C = np.asarray(C, dtype=float)
    D = np.asarray(D, dtype=float).reshape(A.shape[0], -1)
    rank = check_rank_conditions(A, C, D) if check_rank else None
    if rank is not None and not rank.ok:
        return GainDesign(False, f"{rank.condition}: {rank.detail}", options, A, C, D, rank_check=rank)
    start = time.perf_counter()
    attempts: list[str] = []
    for solver in options.solvers:
        status, P, K, Y = _problem_for(A, C, D, options, solver).solve(solver)
        if P is None:
            attempts.append(f"{solver}: {status}")
            continue
        m = observer_matrices(A, C, D, K, Y)
        check = verify_solution(m, P, options)
        if check.passed:
            return GainDesign(
                True, "feasible", options, A, C, D, solver, K, Y, P, m, check,
                time.perf_counter() - start, rank, (*attempts, f"{solver}: {status}, check passed"),
            )
        attempts.append(f"{solver}: {status} but check failed ({'; '.join(check.failures)})")
    reason = f"LMI of Eq. 3-23 infeasible at beta = {options.beta:g} ({'; '.join(attempts)})"
    return GainDesign(False, reason, options, A, C, D, solve_time_s=time.perf_counter() - start,
                      rank_check=rank, attempts=tuple(attempts))


def max_feasible_beta(
    A: ArrayLike, D: ArrayLike, options: DesignOptions, C: ArrayLike = C_IMAGE, rel_tol: float = 1e-3,
    beta_hi: float | None = None,
) -> float:
    """Largest beta for which Eq. 3-23 is feasible (feasibility is monotone in beta), by bisection.

    Returns 0.0 when even beta = 0 is infeasible (then N cannot be made Hurwitz with this A).
    """
    A = np.asarray(A, dtype=float)
    C = np.asarray(C, dtype=float)
    D = np.asarray(D, dtype=float).reshape(A.shape[0], -1)
    problems = {solver: _problem_for(A, C, D, options, solver) for solver in options.solvers}

    def feasible(beta: float) -> bool:
        for solver, lmi in problems.items():
            lmi.beta.value = beta
            _, P, K, Y = lmi.solve(solver)
            if P is not None:
                m = observer_matrices(A, C, D, K, Y)
                if verify_solution(m, P, replace(options, beta=beta)).passed:
                    return True
        return False

    if not feasible(0.0):
        return 0.0
    lo = 0.0
    hi = beta_hi if beta_hi is not None else max(options.beta, 1e-3)
    while feasible(hi):
        lo, hi = hi, 2.0 * hi
        if hi > 1e6:
            return float("inf")
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        if feasible(mid):
            lo = mid
        else:
            hi = mid
    return lo


@dataclass(frozen=True)
class GainCertificate:
    """A Lyapunov matrix P certifying given gains (e.g. the thesis's) at beta, or why none exists."""

    feasible: bool
    beta: float
    P: Array | None
    lmi_max_eig: float


def certify_gains(
    m: ObserverMatrices, beta: float, uub: bool = False, margin: float = 1e-9, solver: str = "CLARABEL"
) -> GainCertificate:
    """Search P > 0 with Eq. 3-23 < 0 for fixed K, Y (an LMI in P alone)."""
    import cvxpy as cp  # lazy: a second to import, and a cached design solves nothing
    n = m.A.shape[0]
    P = cp.Variable((n, n), symmetric=True)
    PN = P @ m.N
    X11 = PN + PN.T + (3.0 if uub else 2.0) * np.eye(n)
    X12 = beta * (P @ m.M)
    block = cp.bmat([[X11, X12], [X12.T, -np.eye(n)]])
    block = 0.5 * (block + block.T)
    prob = cp.Problem(cp.Minimize(0), [P >> margin * np.eye(n), block << -margin * np.eye(2 * n)])
    try:
        prob.solve(solver=solver)
    except cp.error.SolverError:
        return GainCertificate(False, beta, None, float("nan"))
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or P.value is None:
        return GainCertificate(False, beta, None, float("nan"))
    Pv = 0.5 * (P.value + P.value.T)
    lmi_max = float(np.linalg.eigvalsh(lmi_block(m, Pv, beta, uub))[-1])
    return GainCertificate(lmi_max < 0 and np.linalg.eigvalsh(Pv)[0] > 0, beta, Pv, lmi_max)


def max_certified_beta(m: ObserverMatrices, uub: bool = False, rel_tol: float = 1e-3) -> float:
    """Largest beta at which fixed gains still satisfy Eq. 3-23 for some P (0.0 if N is not Hurwitz)."""
    if not certify_gains(m, 0.0, uub).feasible:
        return 0.0
    lo, hi = 0.0, 1.0
    while certify_gains(m, hi, uub).feasible:
        lo, hi = hi, 2.0 * hi
        if hi > 1e6:
            return float("inf")
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if certify_gains(m, mid, uub).feasible else (lo, mid)
    return lo


@dataclass(frozen=True)
class StateBounds:
    """Bounds of Assumptions 2.1-2.3: a box on x and on the camera twist u (component-wise)."""

    x1: tuple[float, float]
    x2: tuple[float, float]
    x3: tuple[float, float]
    camera_linear_max: tuple[float, float, float]
    camera_angular_max: tuple[float, float, float]


def lipschitz_constant_f(bounds: StateBounds, A: ArrayLike | None = None) -> float:
    """sup ||df/dx - A||_2 over the box of Assumptions 2.1-2.3 (A = 0 gives gamma1 of Eq. 3-3).

    df/dx is affine in each of x1, x2, x3, v_c, omega separately, so the spectral norm is convex in each one
    and its maximum over the box is attained at a vertex: the 2^9 vertices are enumerated (an exact sup). By
    the mean value theorem on the convex box this is a Lipschitz constant of f - A x there.
    """
    A = np.zeros((3, 3)) if A is None else np.asarray(A, dtype=float)
    ranges = [
        bounds.x1, bounds.x2, bounds.x3,
        *[(-v, v) for v in bounds.camera_linear_max],
        *[(-w, w) for w in bounds.camera_angular_max],
    ]
    best = 0.0
    for x1, x2, x3, vx, vy, vz, wx, wy, wz in itertools.product(*ranges):
        J = f_jacobian((x1, x2, x3), (vx, vy, vz, wx, wy, wz)) - A
        best = max(best, float(np.linalg.norm(J, 2)))
    return best


def derived_beta(bounds: StateBounds, A: ArrayLike) -> tuple[float, float, float]:
    """beta = sqrt(gamma1^2 + gamma2^2) with gamma1 the Lipschitz constant of f and gamma2 = ||A||_2 (Eq. 3-23)."""
    gamma1 = lipschitz_constant_f(bounds)
    gamma2 = float(np.linalg.norm(np.asarray(A, dtype=float), 2))
    return float(np.hypot(gamma1, gamma2)), gamma1, gamma2


@dataclass(frozen=True)
class UltimateBound:
    """Theorem 3.2 bound on the error (x-coordinates), from V' <= -rho2 V + rho1:

    ||e(t)||^2 <= (lambda_max(P) ||e0||^2 exp(-rho2 t) + rho1 / rho2 (1 - exp(-rho2 t))) / lambda_min(P).
    """

    rho1: float
    rho2: float
    lambda_min_p: float
    lambda_max_p: float

    @property
    def epsilon(self) -> float:
        """The ultimate bound on ||e|| (in x-coordinates: [X/Z, Y/Z, 1/Z])."""
        return float(np.sqrt(self.rho1 / (self.rho2 * self.lambda_min_p)))

    def bound(self, t: ArrayLike, e0_norm: float) -> Array:
        t = np.asarray(t, dtype=float)
        decay = np.exp(-self.rho2 * t)
        v = self.lambda_max_p * e0_norm**2 * decay + self.rho1 / self.rho2 * (1.0 - decay)
        return np.sqrt(v / self.lambda_min_p)


def ultimate_bound(design: GainDesign, D2: ArrayLike, d2_max: float) -> UltimateBound:
    """Ultimate bound of Theorem 3.2 for the disturbance D2 d2 with |d2| <= d2_max.

    From V' <= e^T (Q + I) e + ||P M D2 d2||^2 (Eq. 3-19) with Q + I < 0: V' <= -rho2 V + rho1, where
    rho1 = ||P M D2||^2 d2_max^2 and rho2 = lambda_min(-(Q + I)) / lambda_max(P). (The thesis divides by
    lambda_min(P), which over-states the rate; lambda_max(P) is what the comparison needs.)
    """
    assert design.feasible and design.matrices is not None and design.P is not None
    P = design.P
    m = design.matrices
    Q_plus_I = lyapunov_q(m, P, design.options.beta, uub=True)  # Q + I = ... + 3 I
    neg_max = float(np.linalg.eigvalsh(-Q_plus_I)[0])
    if neg_max <= 0:
        raise ValueError("Q + I is not negative definite: design with uub=True for Theorem 3.2")
    eig_p = np.linalg.eigvalsh(P)
    PMD2 = P @ m.M @ np.asarray(D2, dtype=float).reshape(3, -1)
    rho1 = float(np.linalg.norm(PMD2, 2) ** 2 * d2_max**2)
    return UltimateBound(rho1, neg_max / float(eig_p[-1]), float(eig_p[0]), float(eig_p[-1]))
