"""Closed-form relative motion: it must be an exact solution of the perspective dynamics."""

from __future__ import annotations

import numpy as np
import pytest

from rt_pipeline.core.model import perspective as pd
from rt_pipeline.core.model import synthetic as syn

TWIST = ((0.02, -0.03, 0.01), (0.04, -0.03, 0.08))
START = tuple(np.array([0.0, 0.0, 0.8]) + syn.DOWNWARD @ np.array([0.1, -0.05, 0.8]))


def test_so3_exp_is_a_rotation_and_matches_the_series() -> None:
    w = np.array([0.3, -0.2, 0.5])
    R = syn.so3_exp(w, 0.7)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0)
    series, term = np.eye(3), np.eye(3)
    for k in range(1, 25):
        term = term @ (0.7 * syn.skew(w)) / k
        series = series + term
    np.testing.assert_allclose(R, series, atol=1e-14)


def test_left_jacobian_integral_matches_quadrature() -> None:
    w, t = np.array([0.3, -0.2, 0.5]), 2.0
    s = np.linspace(0.0, t, 4001)
    quad = np.trapezoid([syn.so3_exp(w, si) for si in s], s, axis=0)
    np.testing.assert_allclose(syn.so3_left_jacobian_integral(w, t), quad, atol=1e-6)
    np.testing.assert_allclose(syn.so3_left_jacobian_integral(w * 1e-9, t), t * np.eye(3), atol=1e-8)


@pytest.mark.parametrize("point_kind", ["static", "camera_axis_line", "spiral"])
def test_sampled_state_satisfies_eq_2_12(point_kind: str) -> None:
    """d/dt of the sampled x equals Eq. 2-12 with the sampled u and v_p (central differences)."""
    v, w = TWIST
    if point_kind == "spiral":
        w = (0.0, 0.0, w[2])  # keeps v_pz = 0 for a point in the table plane
    camera = syn.ConstantTwistCamera(v, w)
    point = {
        "static": syn.StaticPoint(START),
        "camera_axis_line": syn.CameraAxisLine(START, 0.04),
        "spiral": syn.SpiralPoint((START[0], START[1], 0.0), 0.05, 0.01, 0.3, 0.6),
    }[point_kind]
    h = 1e-5
    for t in (0.0 + h, 1.3, 4.7):
        truth = syn.sample(camera, point, [t - h, t, t + h])
        numeric = (truth.x[2] - truth.x[0]) / (2 * h)
        analytic = pd.state_derivative(truth.x[1], truth.u[1], truth.v_p[1])
        np.testing.assert_allclose(analytic, numeric, rtol=1e-6, atol=1e-9)
    if point_kind == "camera_axis_line":
        np.testing.assert_allclose(truth.v_p, [[0.04, 0.0, 0.0]] * 3, atol=1e-12)
    if point_kind == "spiral":
        np.testing.assert_allclose(truth.v_p[:, 2], 0.0, atol=1e-12)


def test_sampled_camera_agrees_with_the_closed_form() -> None:
    v, w = TWIST
    exact = syn.ConstantTwistCamera(v, w)
    sampled = syn.SampledCamera(lambda _t: (*v, *w), t_end=9.0, dt=1e-3)
    for t in (0.0, 0.0333, 4.5, 9.0):
        R1, c1 = exact.pose(t)
        R2, c2 = sampled.pose(t)
        np.testing.assert_allclose(R2, R1, atol=1e-12)
        np.testing.assert_allclose(c2, c1, atol=1e-12)


def test_camera_axis_motion_agrees_with_the_closed_form_line() -> None:
    v, w = TWIST
    camera = syn.ConstantTwistCamera(v, w)
    closed = syn.CameraAxisLine(START, 0.04)
    numeric = syn.CameraAxisMotion(START, lambda _t: 0.04, camera, t_end=9.0)
    for t in (0.5, 3.0, 8.9):
        np.testing.assert_allclose(numeric.position(t, camera), closed.position(t, camera), atol=1e-8)
