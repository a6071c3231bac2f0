"""Least-squares camera matrix (Eq. 2-15): rt_pipeline.core.vision.calibration."""

from __future__ import annotations

import numpy as np
import pytest

from rt_pipeline.core.vision.calibration import calibrate, regression_matrix

THETA_TRUE = np.array([552.0, 737.5, 304.0, 331.5])  # f, alpha f, cx, cy (px)


def correspondences(n: int, noise_px: float, seed: int, theta: np.ndarray = THETA_TRUE) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    m = np.column_stack([rng.uniform(-0.5, 0.55, n), rng.uniform(-0.45, 0.2, n)])
    f, af, cx, cy = theta
    pixels = np.column_stack([f * m[:, 0] + cx, af * m[:, 1] + cy]) + noise_px * rng.standard_normal((n, 2))
    return m, pixels


def test_regression_matrix_layout():
    S = regression_matrix([[0.1, -0.2], [0.3, 0.4]])
    assert np.array_equal(S, [[0.1, 0, 1, 0], [0, -0.2, 0, 1], [0.3, 0, 1, 0], [0, 0.4, 0, 1]])


@pytest.mark.parametrize("n", [2, 3, 50])
def test_exact_correspondences_recover_theta(n):
    m, pixels = correspondences(n, 0.0, seed=n)
    result = calibrate(m, pixels)
    assert np.allclose(result.theta, THETA_TRUE, rtol=0, atol=1e-9), result.theta - THETA_TRUE
    assert np.allclose(result.K_c, [[552.0, 0.0, 304.0], [0.0, 737.5, 331.5], [0.0, 0.0, 1.0]], rtol=0, atol=1e-9)
    assert result.residual_rms_px < 1e-9
    assert result.n == n


def test_exact_correspondences_other_theta():
    theta = np.array([800.0, 790.0, 320.0, 240.0])
    m, pixels = correspondences(30, 0.0, seed=3, theta=theta)
    assert np.allclose(calibrate(m, pixels).theta, theta, rtol=0, atol=1e-9)


@pytest.mark.parametrize("seed", range(20))
def test_noisy_correspondences(seed):
    n, noise = 200, 0.5
    m, pixels = correspondences(n, noise, seed=1000 + seed)
    result = calibrate(m, pixels)
    error = result.theta - THETA_TRUE
    assert np.all(np.abs(error) < 1.0), error
    assert result.theta_std.shape == (4,)
    assert np.all(result.theta_std > 0)
    # the reported 1-sigma errors are plausible: the true error is within 5 sigma ...
    assert np.all(np.abs(error) < 5.0 * result.theta_std), (error, result.theta_std)
    # ... and sigma is close to the analytic one, noise * sqrt(diag((S^T S)^-1)), for a known noise level
    S = regression_matrix(m)
    analytic = noise * np.sqrt(np.diag(np.linalg.inv(S.T @ S)))
    assert np.all((result.theta_std > 0.8 * analytic) & (result.theta_std < 1.25 * analytic)), (
        result.theta_std / analytic)
    # per-point Euclidean residual RMS: about sqrt(2) * 0.5 px
    assert 0.6 < result.residual_rms_px < 0.82
    assert result.n == n


def test_errors_shrink_with_more_points():
    small = calibrate(*correspondences(20, 0.5, seed=5))
    large = calibrate(*correspondences(2000, 0.5, seed=5))
    assert np.all(large.theta_std < small.theta_std / 5)


@pytest.mark.parametrize("case", ["all-m1-equal", "all-m2-equal", "one-point", "no-points", "two-equal-points"])
def test_degenerate_input_raises(case):
    m, pixels = correspondences(10, 0.5, seed=11)
    if case == "all-m1-equal":
        m[:, 0] = 0.2
    elif case == "all-m2-equal":
        m[:, 1] = -0.1
    elif case == "one-point":
        m, pixels = m[:1], pixels[:1]
    elif case == "no-points":
        m, pixels = m[:0], pixels[:0]
    else:
        m, pixels = np.repeat(m[:1], 2, axis=0), np.repeat(pixels[:1], 2, axis=0)
    with pytest.raises(ValueError):
        calibrate(m, pixels)


@pytest.mark.parametrize(("m_shape", "p_shape"), [((10, 2), (9, 2)), ((10, 2), (10, 3)), ((10, 3), (10, 3)),
                                                  ((10,), (10,)), ((20,), (10, 2)), ((10, 2, 1), (10, 2, 1))])
def test_mismatched_shapes_raise(m_shape, p_shape):
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError):
        calibrate(rng.uniform(-0.5, 0.5, m_shape), rng.uniform(0, 600, p_shape))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_input_raises(bad):
    m, pixels = correspondences(10, 0.5, seed=2)
    pixels[3, 1] = bad
    with pytest.raises(ValueError):
        calibrate(m, pixels)
