"""Gain scheduling of the UIO for a time-varying A built from the measured camera velocities (Jang 2012, Chapter 6:
"designing an unknown input observer for time-varying A matrix ... can lift some constraints on the camera motion").

A(u) is affine in the twist u = [v_c, omega] (camera frame). Two models:

- ``"chapter6"``: A = [[0, wz, -vcx], [-wz, 0, -vcy], [0, 0, 0]] (``uio_matrices.nominal_A``; what choose_A builds
  from the nominal velocities), scheduled on (v_cx, v_cy, omega_z);
- ``"jacobian"`` (default): A = df/dx at a nominal state x0 (``perspective.f_jacobian``), scheduled on
  (v_cx, v_cy, v_cz, omega_x, omega_y). For planar motion (v_cz = omega_x = omega_y = 0) it is
  [[0, 0, -vcx], [0, 0, -vcy], [0, 0, 0]] and f - A x = 0 exactly: the remainder bound beta of Eq. 3-23 is then
  honest for any beta >= 0. Chapter 6's omega_z entries belong to g(y, u), which the observer evaluates exactly
  from the measured y; kept in A they put |omega_z| into the remainder (see ``beta_required``).

Polytopic design (``design_polytopic``): the velocity box (intervals of the six components) has the vertices
u_i of its scheduled, non-degenerate intervals; A_i = A(u_i). One Lyapunov matrix P and one Y (so E, M constant:
x_hat = z - E y stays continuous), and gains K_i per vertex (or one common K) such that the LMI of Eq. 3-23
(``lmi_design``, with decay rate and the UUB variant) holds at every vertex with N_i = M A_i - K_i C. At a velocity
u inside the box the gains are interpolated with the multilinear weights lambda_i(u) >= 0, sum 1, that give
u = sum lambda_i u_i; since A(u) is affine, A(u) = sum lambda_i A_i, N(u) = sum lambda_i N_i, L(u) likewise, and
the LMI, affine in (N, K) for fixed P, holds at u. Hence, with V = e^T P e:

    V' <= e^T Q(u(t)) e <= -xi V   for every velocity history inside the box, however fast it varies

(quadratic stability: one P for all vertices, so V' never involves u'), whenever ||f_bar(x_hat) - f_bar(x)|| <=
beta ||e|| (Eq. 3-3). The identities of Eq. 3-8/3-9 hold at every u (they are affine in lambda for constant M), so
the error dynamics stay e' = -K(u) C e + M (f(x_hat) - f(x)): A still cancels (``uio_matrices``). The
vertex gains must be evaluated at the velocity the plant has (``ScheduledGains`` does it at every RK4 stage
from the measured twist); an error in the measured twist shifts K(u) against the plant's weights, a perturbation
the certificate does not cover. With ``common_gain=True`` K does not depend on u and that caveat disappears.

If the box lets the parallax velocity (v_cy for D = e1) reach zero the depth is unobservable there and no common
P exists; ``design_polytopic`` says so without solving, naming the bound. An infeasible LMI is diagnosed by
shrinking one interval at a time to its centre; ``PolytopeInfeasibleError.bound`` names the interval(s) that restore
feasibility (or beta / decay_rate when even the box centre is infeasible).

``ScheduledGains`` is the real-time object: built once, ``update(v, w)`` writes K, N, L, A for the current
velocity into preallocated arrays (no large allocation); ``ScheduledObserver`` is the UIO of Eq. 3-5 with
(N, L, A) re-evaluated at every RK4 stage's velocity. Pure numpy/cvxpy; no I/O.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rt_pipeline.core.design.lmi import DesignOptions, lmi_block, lyapunov_q, max_feasible_beta, solve_problem
from rt_pipeline.core.design.uio_matrices import (
    C_IMAGE,
    ObserverMatrices,
    check_identities,
    free_directions,
    nominal_A,
    observer_matrices,
    separation_matrices,
)
from rt_pipeline.core.model.perspective import f_jacobian
from rt_pipeline.errors import PolytopeInfeasibleError

Array = NDArray[np.float64]

TWIST_NAMES = ("v_cx", "v_cy", "v_cz", "omega_x", "omega_y", "omega_z")
#: the twist components each A model depends on
MODEL_COMPONENTS = {"chapter6": (0, 1, 5), "jacobian": (0, 1, 2, 3, 4)}


def a_matrix(u: ArrayLike, model: str = "jacobian", x_nominal: ArrayLike = (0.0, 0.0, 1.25)) -> Array:
    """A(u) of the chosen model (Chapter 6's nominal A, or df/dx at x_nominal); affine in u."""
    u = np.asarray(u, dtype=float)
    if model == "chapter6":
        return nominal_A(u[:3], u[3:])
    if model == "jacobian":
        return f_jacobian(x_nominal, u)
    raise ValueError(f"A model must be 'chapter6' or 'jacobian', got {model!r}")


@dataclass(frozen=True)
class VelocityBox:
    """Intervals [lo_i, hi_i] of the measured twist [v_cx, v_cy, v_cz, omega_x, omega_y, omega_z] (m/s, rad/s).

    ``names`` label each interval in messages (e.g. the config key it came from).
    """

    lo: tuple[float, float, float, float, float, float]
    hi: tuple[float, float, float, float, float, float]
    names: tuple[str, ...] = TWIST_NAMES

    def __post_init__(self) -> None:
        if len(self.lo) != 6 or len(self.hi) != 6 or len(self.names) != 6:
            raise ValueError("a velocity box needs 6 lower bounds, 6 upper bounds and 6 names")
        for name, a, b in zip(self.names, self.lo, self.hi, strict=True):
            if not (math.isfinite(a) and math.isfinite(b) and a <= b):
                raise ValueError(f"{name}: the interval [{a}, {b}] is not a finite interval with lo <= hi")

    @classmethod
    def from_bounds(cls, linear_max: Sequence[float], angular_max: Sequence[float],
                    linear_key: str = "bounds.camera_linear_max_mps",
                    angular_key: str = "bounds.camera_angular_max_radps") -> VelocityBox:
        """The symmetric box |v_i| <= linear_max_i, |omega_i| <= angular_max_i of Assumption 2.1."""
        m = [float(v) for v in (*linear_max, *angular_max)]
        names = tuple(f"{linear_key}[{i}] ({TWIST_NAMES[i]})" for i in range(3)) + tuple(
            f"{angular_key}[{i}] ({TWIST_NAMES[3 + i]})" for i in range(3))
        return cls(tuple(-v for v in m), tuple(m), names)  # type: ignore[arg-type]

    @classmethod
    def around(cls, linear: Sequence[float], angular: Sequence[float],
               linear_amplitude: Sequence[float] = (0.0, 0.0, 0.0),
               angular_amplitude: Sequence[float] = (0.0, 0.0, 0.0),
               linear_margin: float = 0.0, angular_margin: float = 0.0,
               linear_key: str = "camera_motion.linear_mps", angular_key: str = "camera_motion.angular_radps",
               ) -> VelocityBox:
        """nominal +- (amplitude + margin) per component: the velocities an experiment's motion profile visits."""
        nominal = [float(v) for v in (*linear, *angular)]
        spread = [float(a) + linear_margin for a in linear_amplitude] + [float(a) + angular_margin
                                                                         for a in angular_amplitude]
        names = tuple(f"{linear_key}[{i}] +- amplitude ({TWIST_NAMES[i]})" for i in range(3)) + tuple(
            f"{angular_key}[{i}] +- amplitude ({TWIST_NAMES[3 + i]})" for i in range(3))
        return cls(tuple(c - s for c, s in zip(nominal, spread, strict=True)),  # type: ignore[arg-type]
                   tuple(c + s for c, s in zip(nominal, spread, strict=True)), names)  # type: ignore[arg-type]

    @property
    def centre(self) -> tuple[float, ...]:
        return tuple(0.5 * (a + b) for a, b in zip(self.lo, self.hi, strict=True))

    def contains(self, u: Sequence[float], tol: float = 1e-12) -> bool:
        return all(a - tol <= v <= b + tol for v, a, b in zip(u, self.lo, self.hi, strict=True))

    def describe(self, i: int) -> str:
        return f"{self.names[i]} in [{self.lo[i]:.4g}, {self.hi[i]:.4g}]"


@dataclass(frozen=True)
class PolytopeOptions(DesignOptions):
    """Options of the polytopic design: the LMI of Eq. 3-23 as ``lmi_design.DesignOptions`` plus the model.

    common_gain: one K for all vertices (then N(u) is affine in u) instead of vertex gains.
    x_nominal: the state at which the ``"jacobian"`` model is evaluated (its entries matter only when
    v_cz, omega_x or omega_y vary).
    """

    common_gain: bool = False
    a_model: str = "jacobian"
    x_nominal: tuple[float, float, float] = (0.0, 0.0, 1.25)
    diagnose: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.a_model not in MODEL_COMPONENTS:
            raise ValueError(f"a_model must be one of {tuple(MODEL_COMPONENTS)}, got {self.a_model!r}")
        if len(self.x_nominal) != 3 or not self.x_nominal[2] > 0.0:
            raise ValueError(f"x_nominal must be [x1, x2, x3] with x3 > 0, got {self.x_nominal}")

    @property
    def design_options(self) -> DesignOptions:
        """The options of a single (vertex) design, without the polytope's own fields."""
        return DesignOptions(**{f.name: getattr(self, f.name) for f in fields(DesignOptions)})


@dataclass(frozen=True)
class VertexCheck:
    """numpy check at one vertex: Eq. 3-23's largest eigenvalue, N's spectral abscissa, the identities."""

    u: tuple[float, ...]
    lmi_max_eig: float
    n_max_real_eig: float
    md_residual: float
    identity_residual: float
    certified_decay_rate: float

    @property
    def passed(self) -> bool:
        return self.lmi_max_eig < 0.0 and self.n_max_real_eig < 0.0


@dataclass(frozen=True)
class PolytopicDesign:
    """A common-P design over a velocity box (see the module docstring for what it guarantees).

    certified_decay_rate: min over the vertices of the largest xi with Q_i + xi P <= 0 (V' <= -xi V, the
    number ``GainDesign.certified_decay_rate`` gives for one A). beta_required: sup ||df/dx - A(u)|| over the
    state box and the velocity box (when a state box is given): the beta the certificate needs to cover the
    real plant there.
    """

    box: VelocityBox
    options: PolytopeOptions
    C: Array
    D: Array
    P: Array
    Y: Array
    E: Array
    M: Array
    scheduled: tuple[int, ...]
    vertices_u: Array  # (nv, 6)
    A_vertices: Array  # (nv, 3, 3)
    K_vertices: Array  # (nv, 3, 2)
    N_vertices: Array
    L_vertices: Array
    checks: tuple[VertexCheck, ...]
    certified_decay_rate: float
    solver: str
    solve_time_s: float
    attempts: tuple[str, ...]
    beta_required: float | None = None
    guarantee: str = ""

    def matrices_at_vertex(self, i: int) -> ObserverMatrices:
        return observer_matrices(self.A_vertices[i], self.C, self.D, self.K_vertices[i], self.Y)

    @property
    def n_vertices(self) -> int:
        return int(self.vertices_u.shape[0])


def _scheduled_components(box: VelocityBox, model: str) -> tuple[int, ...]:
    return tuple(i for i in MODEL_COMPONENTS[model] if box.hi[i] > box.lo[i])


def _vertices(box: VelocityBox, scheduled: tuple[int, ...]) -> tuple[Array, tuple[tuple[int, ...], ...]]:
    """Vertex twists (the unscheduled components at their interval centre) and their bit patterns."""
    centre = np.array(box.centre)
    bits = tuple(itertools.product((0, 1), repeat=len(scheduled)))
    us = np.empty((len(bits), 6))
    for k, b in enumerate(bits):
        u = centre.copy()
        for j, i in enumerate(scheduled):
            u[i] = box.hi[i] if b[j] else box.lo[i]
        us[k] = u
    return us, bits


def parallax_range(box: VelocityBox, C: ArrayLike, D: ArrayLike, model: str = "jacobian",
                   x_nominal: ArrayLike = (0.0, 0.0, 1.25)) -> tuple[float, float]:
    """Range over the box of p(u) = -U^T A(u)[:2, 2], the velocity that makes depth observable through the free
    direction U of Y (v_cy for D = e1 at v_cz = 0). A common P needs p of one sign on the whole box."""
    U = free_directions(C, D)
    if U.shape[1] == 0:
        return (math.inf, math.inf)
    comps = MODEL_COMPONENTS[model]
    ranges = [(box.lo[i], box.hi[i]) if i in comps else (box.centre[i],) for i in range(6)]
    values = [-float(U[:, 0] @ a_matrix(u, model, x_nominal)[:2, 2]) for u in itertools.product(*ranges)]
    return (min(values), max(values))


def model_remainder_bound(box: VelocityBox, state_box: Sequence[tuple[float, float]], model: str = "jacobian",
                          x_nominal: ArrayLike = (0.0, 0.0, 1.25)) -> float:
    """sup ||df/dx(x, u) - A(u)||_2 over the state box x the velocity box (multi-affine: vertex enumeration)."""
    ranges = [tuple(sorted(set(r))) for r in state_box] + [tuple(sorted({a, b})) for a, b in
                                                            zip(box.lo, box.hi, strict=True)]
    best = 0.0
    for x1, x2, x3, *u in itertools.product(*ranges):
        J = f_jacobian((x1, x2, x3), u) - a_matrix(u, model, x_nominal)
        best = max(best, float(np.linalg.norm(J, 2)))
    return best


class _PolytopeProblem:
    """Eq. 3-23 at every vertex with one P and one P_Y; P_K per vertex (or common)."""

    def __init__(self, A_list: list[Array], C: Array, D: Array, options: PolytopeOptions, p_min: float) -> None:
        import cvxpy as cp  # lazy: a second to import, and a cached design solves nothing
        n = 3
        F, G = separation_matrices(C, D)
        I_FC = np.eye(n) + F @ C
        self.P = cp.Variable((n, n), symmetric=True, name="P")
        self.PY = cp.Variable((n, C.shape[0]), name="P_Y")
        n_k = 1 if options.common_gain else len(A_list)
        self.PK = [cp.Variable((n, C.shape[0]), name=f"P_K{i}") for i in range(n_k)]
        PM = self.P @ I_FC + self.PY @ G @ C
        weight = 3.0 if options.uub else 2.0
        cons = [self.P >> p_min * np.eye(n)]
        for i, A in enumerate(A_list):
            PK = self.PK[0 if options.common_gain else i]
            PN = self.P @ I_FC @ A + self.PY @ G @ C @ A - PK @ C
            X11 = PN + PN.T + weight * np.eye(n) + 2.0 * options.decay_rate * self.P
            X12 = options.beta * PM
            block = cp.bmat([[X11, X12], [X12.T, -np.eye(n)]])
            cons.append(0.5 * (block + block.T) << -options.margin * np.eye(2 * n))
        self.problem = cp.Problem(cp.Minimize(0), cons)
        self.n_vertices = len(A_list)
        self.common = options.common_gain

    def solve(self, solver: str) -> tuple[str, Array | None, Array | None, list[Array] | None]:
        status, ok = solve_problem(self.problem, solver, self.P)
        if not ok:
            return status, None, None, None
        P = 0.5 * (self.P.value + self.P.value.T)
        Y = np.linalg.solve(P, self.PY.value)
        Ks = [np.linalg.solve(P, pk.value) for pk in self.PK]
        if self.common:
            Ks = Ks * self.n_vertices
        return str(status), P, Y, Ks


def _check_vertex(m: ObserverMatrices, P: Array, u: Array, options: PolytopeOptions) -> VertexCheck:
    block = lmi_block(m, P, options.beta, options.uub, options.decay_rate)
    lmi_max = float(np.linalg.eigvalsh(0.5 * (block + block.T))[-1])
    n_max = float(np.max(np.linalg.eigvals(m.N).real))
    res = check_identities(m)
    Q = lyapunov_q(m, P, options.beta, options.uub)
    Li = np.linalg.inv(np.linalg.cholesky(P))
    xi = float(np.linalg.eigvalsh(Li @ (-Q) @ Li.T)[0])
    return VertexCheck(tuple(float(v) for v in u), lmi_max, n_max, res.md, res.nm_lc_ma, xi)


def _try_solve(A_list: list[Array], C: Array, D: Array, us: Array, options: PolytopeOptions
               ) -> tuple[bool, dict]:
    import cvxpy as cp  # lazy: a second to import, and a cached design solves nothing
    attempts = []
    for solver in options.solvers:
        p_min = max(options.p_min, 1.0) if solver == "SCS" else options.p_min
        status, P, Y, Ks = _PolytopeProblem(A_list, C, D, options, p_min).solve(solver)
        if P is None:
            attempts.append(f"{solver}: {status}")
            if status == cp.INFEASIBLE:
                break  # a certificate of infeasibility: SCS would only take longer to agree
            continue
        ms = [observer_matrices(A, C, D, K, Y) for A, K in zip(A_list, Ks, strict=True)]
        checks = [_check_vertex(m, P, u, options) for m, u in zip(ms, us, strict=True)]
        bad = [c for c in checks if not c.passed or c.md_residual > options.check_tol
               or c.identity_residual > options.check_tol]
        if bad:
            attempts.append(f"{solver}: {status} but the numpy check failed at {len(bad)} vertex(es) "
                            f"(largest LMI eigenvalue {max(c.lmi_max_eig for c in bad):.3g})")
            continue
        attempts.append(f"{solver}: {status}, check passed at {len(checks)} vertices")
        return True, dict(solver=solver, P=P, Y=Y, Ks=Ks, ms=ms, checks=checks, attempts=attempts)
    return False, dict(attempts=attempts)


def design_polytopic(box: VelocityBox, D: ArrayLike, options: PolytopeOptions, C: ArrayLike = C_IMAGE,
                     state_box: Sequence[tuple[float, float]] | None = None) -> PolytopicDesign:
    """One P, one Y and vertex gains K_i with Eq. 3-23 at every vertex of the box; raises PolytopeInfeasibleError."""
    start = time.perf_counter()
    C = np.asarray(C, dtype=float)
    D = np.asarray(D, dtype=float).reshape(3, -1)
    model, x0 = options.a_model, options.x_nominal
    p_lo, p_hi = parallax_range(box, C, D, model, x0)
    if not (p_lo > 0.0 or p_hi < 0.0):
        culprits = _parallax_culprits(box, C, D, model, x0)
        raise PolytopeInfeasibleError(
            ", ".join(box.names[i] for i in culprits),
            f"no common Lyapunov matrix over the velocity box: the parallax velocity that makes depth observable "
            f"(p = -U^T A(u)[:2, 2]: v_cy for D = e1, v_cx for D = e2) spans [{p_lo:.4g}, {p_hi:.4g}] m/s and so "
            "reaches zero, where the depth error cannot decay (Eq. 3-21 fails at s = 0); "
            + "; ".join(box.describe(i) for i in culprits)
            + " contains it. Schedule over a box that keeps this velocity away from zero.")
    scheduled = _scheduled_components(box, model)
    us, _ = _vertices(box, scheduled)
    A_list = [a_matrix(u, model, x0) for u in us]
    ok, out = _try_solve(A_list, C, D, us, options)
    if not ok:
        raise _diagnose(box, C, D, options, scheduled, out["attempts"])
    P, Y = out["P"], out["Y"]
    ms: list[ObserverMatrices] = out["ms"]
    checks: list[VertexCheck] = out["checks"]
    beta_required = model_remainder_bound(box, state_box, model, x0) if state_box is not None else None
    xi = min(c.certified_decay_rate for c in checks)
    honest = ""
    if beta_required is not None:
        honest = (f" The box's remainder bound is {beta_required:.4g} "
                  + ("<= beta: the certificate covers the real plant there." if beta_required <= options.beta else
                     f"> beta = {options.beta:.4g}: the certificate covers the real plant only where "
                     "||df/dx - A(u)|| <= beta."))
    guarantee = (
        f"Quadratic stability with one P over {len(us)} vertices: V = e^T P e has V' <= -{xi:.4g} V for every velocity "
        "history inside the box, however fast it varies (gains interpolated with the velocity's own convex weights), "
        f"whenever ||f_bar(x_hat) - f_bar(x)|| <= {options.beta:.4g} ||e|| (Eq. 3-3). Outside the box the velocity is "
        "clamped for the gains and nothing is guaranteed." + honest)
    return PolytopicDesign(
        box=box, options=options, C=C, D=D, P=P, Y=Y, E=ms[0].E, M=ms[0].M, scheduled=scheduled, vertices_u=us,
        A_vertices=np.array([m.A for m in ms]), K_vertices=np.array([m.K for m in ms]),
        N_vertices=np.array([m.N for m in ms]), L_vertices=np.array([m.L for m in ms]), checks=tuple(checks),
        certified_decay_rate=xi, solver=out["solver"], solve_time_s=time.perf_counter() - start,
        attempts=tuple(out["attempts"]), beta_required=beta_required, guarantee=guarantee,
    )


def _parallax_culprits(box: VelocityBox, C: Array, D: Array, model: str, x0: ArrayLike) -> list[int]:
    """The intervals whose shrinking to their centre keeps p away from zero (else every interval p depends on)."""
    varying = [i for i in MODEL_COMPONENTS[model] if box.hi[i] > box.lo[i]]
    fixes = []
    for i in varying:
        c = 0.5 * (box.lo[i] + box.hi[i])
        shrunk = replace(box, lo=_set(box.lo, i, c), hi=_set(box.hi, i, c))
        lo, hi = parallax_range(shrunk, C, D, model, x0)
        if lo > 0.0 or hi < 0.0:
            fixes.append(i)
    if fixes:
        return fixes
    U = free_directions(C, D)
    centre = np.array(box.centre)
    base = float(U[:, 0] @ a_matrix(centre, model, x0)[:2, 2])
    depends = []
    for i in varying:  # p is affine in u: a unit step shows what it depends on
        probe = centre.copy()
        probe[i] += 1.0
        if abs(float(U[:, 0] @ a_matrix(probe, model, x0)[:2, 2]) - base) > 1e-12:
            depends.append(i)
    return depends or varying


def _set(t: tuple[float, ...], i: int, v: float) -> tuple[float, ...]:
    return tuple(v if k == i else x for k, x in enumerate(t))


def _diagnose(box: VelocityBox, C: Array, D: Array, options: PolytopeOptions, scheduled: tuple[int, ...],
              attempts: list[str]) -> PolytopeInfeasibleError:
    head = f"LMI of Eq. 3-23 infeasible over the velocity box with one P ({'; '.join(attempts)})"
    p_lo, p_hi = parallax_range(box, C, D, options.a_model, options.x_nominal)
    if not options.diagnose:
        return PolytopeInfeasibleError(", ".join(box.names[i] for i in scheduled), head)
    model, x0 = options.a_model, options.x_nominal
    centre = np.array(box.centre)
    A_c = a_matrix(centre, model, x0)
    ok, _ = _try_solve([A_c], C, D, centre[None, :], options)
    if not ok:
        best = max_feasible_beta(A_c, D, replace(options.design_options, beta=max(options.beta, 1e-3)), C)
        what = "beta" if best < options.beta else "decay_rate"
        return PolytopeInfeasibleError(
            what, f"{head}; it is infeasible even at the box centre u = {centre.round(4).tolist()}: the largest "
                  f"feasible beta there is {best:.4g} (beta = {options.beta:.4g}, decay_rate = {options.decay_rate:g}),"
                  f" so the bound at fault is {what}, not the box")
    culprits = []
    for i in scheduled:
        c = 0.5 * (box.lo[i] + box.hi[i])
        shrunk = replace(box, lo=_set(box.lo, i, c), hi=_set(box.hi, i, c))
        sched = _scheduled_components(shrunk, model)
        us, _ = _vertices(shrunk, sched)
        if _try_solve([a_matrix(u, model, x0) for u in us], C, D, us, options)[0]:
            culprits.append(i)
    if culprits:
        return PolytopeInfeasibleError(", ".join(box.names[i] for i in culprits),
                                  f"{head}; it becomes feasible when one of these intervals is shrunk to its centre: "
                                  + "; ".join(box.describe(i) for i in culprits)
                                  + f" is too wide for beta = {options.beta:.4g} (the parallax velocity spans "
                                  f"[{p_lo:.4g}, {p_hi:.4g}] m/s over the box; with D = e1 Eq. 3-23 is feasible only "
                                  "for beta below about its smallest magnitude / sqrt(2))")
    return PolytopeInfeasibleError(", ".join(box.names[i] for i in scheduled),
                              f"{head}; no single interval is at fault (shrinking any one of them does not help): the "
                              "box as a whole (" + "; ".join(box.describe(i) for i in scheduled) + ") is too large")


__all__ = [
    "MODEL_COMPONENTS",
    "TWIST_NAMES",
    "PolytopeOptions",
    "PolytopicDesign",
    "VelocityBox",
    "VertexCheck",
    "a_matrix",
    "design_polytopic",
    "model_remainder_bound",
    "parallax_range",
]
