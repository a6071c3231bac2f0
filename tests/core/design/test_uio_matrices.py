"""Observer matrices (Eq. 3-6), identities (Eqs. 3-8, 3-9) and the rank conditions of Section 3.4."""

from __future__ import annotations

import numpy as np
import pytest

from rt_pipeline.core.design.uio_matrices import (
    C_IMAGE,
    check_identities,
    check_rank_conditions,
    free_directions,
    invariant_zeros,
    is_hurwitz,
    noise_response,
    nominal_A,
    observer_matrices,
    separation_matrices,
)
from rt_pipeline.experiment.config import list_experiments, load_config

SETS = list_experiments()


def thesis_matrices(name: str):
    cfg = load_config(name)
    assert cfg.thesis is not None
    return cfg, observer_matrices(cfg.thesis.A, C_IMAGE, cfg.observer.D, cfg.thesis.K, cfg.thesis.Y)


def test_all_seven_sets_are_shipped() -> None:
    assert SETS == ["exp1_set1", "exp1_set2", "exp1_set3", "exp1_set4", "exp2_set1", "exp2_set2", "exp2_set3"]


@pytest.mark.parametrize("name", SETS)
def test_thesis_gains_satisfy_the_identities(name: str) -> None:
    _, m = thesis_matrices(name)
    res = check_identities(m)
    assert res.md <= 1e-12 and res.nm_lc_ma <= 1e-12, res


@pytest.mark.parametrize("name", SETS)
def test_thesis_gains_give_a_hurwitz_n_with_the_eigenvalues_that_follow(name: str) -> None:
    """M's first two rows vanish for the thesis's Y, so N is block triangular: eig(N) = eig(-K_top) and (MA)_33.

    (MA)_33 is Y32 A23 for D = e1 and Y31 A13 for D = e2, the rate the LMI certified for the depth.
    """
    cfg, m = thesis_matrices(name)
    np.testing.assert_allclose(m.M[:2], 0.0, atol=1e-12)
    d = int(np.argmax(np.abs(np.array(cfg.observer.D).ravel())))
    depth_rate = m.Y[2, 1 - d] * m.A[1 - d, 2]
    expected = np.sort(np.concatenate([np.linalg.eigvals(-m.K[:2, :2]).real, [depth_rate]]))
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(m.N).real), expected, atol=1e-12)
    assert is_hurwitz(m.N)


def test_the_trap_thesis_n_certifies_a_depth_rate_the_plant_does_not_have() -> None:
    """exp1_set1: eig(N) has -1.77 for the depth; the real error dynamics -KC + M df/dx give -Y32 v_cy."""
    cfg, m = thesis_matrices("exp1_set1")
    u = cfg.camera_motion.twist(0.0)
    resp = noise_response(m, (0.0, 0.0, 1.25), u, cfg.camera.K_c)
    assert min(np.linalg.eigvals(m.N).real) == pytest.approx(1.1793 * -1.5)
    slowest = max(resp.error_rates.real)
    assert slowest == pytest.approx(-1.1793 * u[1], rel=1e-6)  # -Y32 v_cy = -0.059 1/s


@pytest.mark.parametrize("name", SETS)
def test_thesis_a_meets_the_rank_conditions(name: str) -> None:
    _cfg, m = thesis_matrices(name)
    assert check_rank_conditions(m.A, C_IMAGE, m.D).ok


def test_rank_condition_fails_at_zero_when_the_depth_is_not_excited() -> None:
    """D = e1 and v_cy = 0: [[sI - A, D], [C, 0]] drops rank at s = 0 (A23 = 0, A33 = 0)."""
    A = nominal_A((0.02, 0.0, 0.0), (0.0, 0.0, -0.05))
    result = check_rank_conditions(A, C_IMAGE, [[1.0], [0.0], [0.0]])
    assert not result.ok and result.condition == "Eq. 3-21"
    zeros = invariant_zeros(A, C_IMAGE, [[1.0], [0.0], [0.0]])
    assert zeros.size == 1 and abs(zeros[0]) < 1e-9
    R = np.block([[-A, np.array([[1.0], [0.0], [0.0]])], [C_IMAGE, np.zeros((2, 1))]])
    assert np.linalg.matrix_rank(R) < 4


def test_invariant_zero_at_a33_when_a23_vanishes() -> None:
    A = np.array([[0.3, -0.2, 0.7], [0.1, -0.4, 0.0], [0.5, 0.6, -1.7]])
    zeros = invariant_zeros(A, C_IMAGE, [[1.0], [0.0], [0.0]])
    assert zeros.size == 1 and zeros[0] == pytest.approx(-1.7)
    assert invariant_zeros(A + np.array([[0, 0, 0], [0, 0, 0.01], [0, 0, 0]]), C_IMAGE, [[1.0], [0.0], [0.0]]).size == 0


def test_rank_cd_must_equal_rank_d() -> None:
    result = check_rank_conditions(np.eye(3), C_IMAGE, [[0.0], [0.0], [1.0]])
    assert not result.ok and result.condition == "rank(CD) = rank(D)"


def test_matrices_reject_wrong_shapes_and_non_finite_entries() -> None:
    A = nominal_A((0.01, 0.05, 0.0), (0, 0, -0.05))
    with pytest.raises(ValueError, match="K must have shape"):
        observer_matrices(A, C_IMAGE, [1.0, 0.0, 0.0], np.zeros((2, 2)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        observer_matrices(A, C_IMAGE, [1.0, 0.0, 0.0], np.full((3, 2), np.nan), np.zeros((3, 2)))


def test_pixel_error_moves_x3_hat_by_e32_over_alpha_f() -> None:
    cfg, m = thesis_matrices("exp2_set1")
    resp = noise_response(m, (0.0, 0.0, 1.25), cfg.camera_motion.twist(0.0), cfg.camera.K_c)
    assert abs(resp.immediate[2, 1]) == pytest.approx(abs(m.E[2, 1]) / cfg.camera.K_c[1][1])
    assert resp.depth_immediate_m[1] == pytest.approx(abs(m.E[2, 1]) / cfg.camera.K_c[1][1] / 1.25**2)


@pytest.mark.parametrize(("D", "U"), [((1.0, 0.0, 0.0), (0.0, 1.0)), ((0.0, 1.0, 0.0), (1.0, 0.0)),
                                      ((0.0, 0.0, 1.0), None)])
def test_free_directions_span_the_part_of_y_that_acts(D, U) -> None:
    got = free_directions(C_IMAGE, np.array(D).reshape(3, 1))
    _, G = separation_matrices(C_IMAGE, np.array(D).reshape(3, 1))
    assert np.allclose(got @ got.T, G)  # an orthonormal basis of range(G): Y G = (Y U) U^T
    if U is not None:
        assert got[:, 0] == pytest.approx(U)  # signed so that its largest entry is positive
