"""Gain design by the LMI of Eq. 3-23: every returned design is checked, every rejection is real."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rt_pipeline.core.design.lmi import (
    DesignOptions,
    StateBounds,
    certify_gains,
    design_gains,
    lipschitz_constant_f,
    lmi_block,
    lyapunov_q,
    max_certified_beta,
    max_feasible_beta,
    verify_solution,
)
from rt_pipeline.core.design.uio_matrices import C_IMAGE, check_identities, invariant_zeros, observer_matrices
from rt_pipeline.core.model.perspective import f_jacobian
from rt_pipeline.experiment.config import list_experiments, load_config
from rt_pipeline.experiment.gains import choose_A, make_gains

SETS = list_experiments()


def assert_valid_design(design, tol: float = 1e-12) -> None:
    assert design.feasible, design.reason
    m = design.matrices
    res = check_identities(m)
    assert res.md <= tol and res.nm_lc_ma <= tol, res
    # independent of verify_solution: recompute the LMI block and Q from scratch
    P = design.P
    assert np.linalg.eigvalsh(P)[0] > 0
    block = lmi_block(m, P, design.options.beta, design.options.uub, design.options.decay_rate)
    assert np.linalg.eigvalsh(block)[-1] < 0
    Q = lyapunov_q(m, P, design.options.beta, design.options.uub)
    assert np.linalg.eigvalsh(Q + 2 * design.options.decay_rate * P)[-1] < 0  # the Schur complement, Eq. 3-7
    assert np.max(np.linalg.eigvals(m.N).real) < 0


@pytest.mark.parametrize("name", SETS)
def test_designed_gains_for_every_set_pass_the_lmi_check(name: str) -> None:
    cfg = load_config(name)
    gains = make_gains(cfg, "design", find_max_beta=False)
    assert_valid_design(gains.design)
    assert gains.design.solver == "CLARABEL"


@pytest.mark.parametrize("name", SETS)
def test_largest_feasible_beta_is_the_small_gain_limit(name: str) -> None:
    """With nominal A the depth mode has H-infinity gain -> 1/|v| (v: the velocity that excites the depth),
    so Eq. 3-23 is feasible for beta just below |v| / sqrt(2) and not above: an analytic check of the design."""
    cfg = load_config(name)
    A = choose_A(cfg, "nominal")
    d = int(np.argmax(np.abs(np.array(cfg.observer.D).ravel())))
    v_depth = abs(cfg.camera_motion.linear_mps[1 - d])
    beta_max = max_feasible_beta(A, cfg.observer.D, DesignOptions(beta=0.01), rel_tol=1e-3)
    assert beta_max == pytest.approx(v_depth / np.sqrt(2), rel=0.02)


@pytest.mark.parametrize("name", SETS)
def test_bound_derived_beta_is_infeasible_and_the_thesis_gains_certify_only_a_smaller_one(name: str) -> None:
    cfg = load_config(name)
    gains = make_gains(cfg, "thesis")
    beta_derived = gains.beta_derived[0]
    A = choose_A(cfg, "nominal")
    assert not design_gains(A, cfg.observer.D, DesignOptions(beta=beta_derived)).feasible
    assert not certify_gains(gains.matrices, beta_derived).feasible
    beta_thesis = max_certified_beta(gains.matrices)
    assert 0 < beta_thesis < beta_derived
    assert certify_gains(gains.matrices, 0.98 * beta_thesis).feasible


def test_uub_variant_is_stricter() -> None:
    cfg = load_config("exp2_set3")
    A, D = choose_A(cfg), cfg.observer.D
    plain = max_feasible_beta(A, D, DesignOptions(beta=0.01))
    uub = max_feasible_beta(A, D, DesignOptions(beta=0.01, uub=True))
    assert uub < plain
    assert_valid_design(design_gains(A, D, DesignOptions(beta=0.9 * uub, uub=True)))


def test_decay_rate_is_certified() -> None:
    cfg = load_config("exp1_set1")
    design = design_gains(choose_A(cfg), cfg.observer.D, DesignOptions(beta=0.01, decay_rate=0.2))
    assert_valid_design(design)
    assert design.certified_decay_rate >= 2 * 0.2 * 0.999  # V' <= -2 alpha V


def test_solver_fallback_to_scs() -> None:
    cfg = load_config("exp1_set1")
    design = design_gains(choose_A(cfg), cfg.observer.D, DesignOptions(beta=0.01, solvers=("SCS",)))
    assert design.solver == "SCS"
    assert_valid_design(design, tol=1e-10)


def test_a_tampered_solution_fails_the_check() -> None:
    cfg = load_config("exp1_set1")
    design = design_gains(choose_A(cfg), cfg.observer.D, DesignOptions(beta=0.01))
    m = design.matrices
    bad_K = m.K.copy()
    bad_K[2, 1] += 5.0  # keeps the identities (they hold for any K) but breaks the LMI
    tampered = observer_matrices(m.A, m.C, m.D, bad_K, m.Y)
    check = verify_solution(tampered, design.P, design.options)
    assert not check.passed and "LMI" in check.failures[0]
    broken = replace(m, L=m.L + 1e-6)
    assert not verify_solution(broken, design.P, design.options).passed


def test_lipschitz_constant_bounds_the_jacobian_inside_the_box() -> None:
    bounds = StateBounds((-0.5, 0.6), (-0.46, 0.18), (0.5, 3.3), (0.05, 0.05, 0.05), (0.12, 0.12, 0.12))
    gamma = lipschitz_constant_f(bounds)
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(2000):
        x = [rng.uniform(*bounds.x1), rng.uniform(*bounds.x2), rng.uniform(*bounds.x3)]
        u = np.concatenate([rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.12, 0.12, 3)])
        worst = max(worst, np.linalg.norm(f_jacobian(x, u), 2))
    assert worst <= gamma + 1e-12
    assert worst > 0.8 * gamma  # and it is not a loose bound


# -- property tests over random A and D ------------------------------------------------------------------
entries = st.floats(-1.5, 1.5, allow_nan=False, allow_infinity=False)
matrices = st.lists(entries, min_size=9, max_size=9).map(lambda v: np.array(v).reshape(3, 3))
d_vectors = st.one_of(
    st.sampled_from([(1.0, 0.0, 0.0), (0.0, 1.0, 0.0)]),
    st.tuples(entries, entries, st.floats(-1.0, 1.0)),
).map(lambda v: np.array(v, dtype=float).reshape(3, 1))


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(matrices, d_vectors, st.floats(0.005, 2.0), st.booleans(), st.booleans())
def test_every_design_is_valid_and_every_rejection_is_real(A, D, beta, uub, zero_a23) -> None:
    if zero_a23:
        A = A.copy()
        A[1, 2] = 0.0  # for D = e1 this puts an invariant zero at s = A33
    design = design_gains(A, D, DesignOptions(beta=beta, uub=uub))
    if design.feasible:
        assert_valid_design(design, tol=1e-10)
        return
    reason = design.reason
    if reason.startswith("rank(D)"):
        assert np.linalg.matrix_rank(D) < 1
    elif reason.startswith("rank(CD)"):
        assert np.linalg.matrix_rank(C_IMAGE @ D, tol=1e-9) != np.linalg.matrix_rank(D, tol=1e-9)
    elif reason.startswith("Eq. 3-21"):
        zeros = invariant_zeros(A, C_IMAGE, D)
        assert zeros.size > 0
        s = zeros[0]
        R = np.block([[s * np.eye(3) - A, D], [C_IMAGE, np.zeros((2, 1))]])
        assert np.linalg.svd(R, compute_uv=False)[-1] < 1e-6 * max(1.0, np.linalg.norm(A))
    else:
        assert reason.startswith("LMI of Eq. 3-23 infeasible"), reason
        best = max_feasible_beta(A, D, DesignOptions(beta=beta, uub=uub))
        assert best < beta  # the requested beta really is above what this A allows
        if best > 1e-3:
            assert design_gains(A, D, DesignOptions(beta=0.97 * best, uub=uub)).feasible
