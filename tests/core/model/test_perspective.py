"""Perspective dynamics (Eqs. 2-5 to 2-13): analytic identities and finite differences."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rt_pipeline.core.model import perspective as pd

finite = st.floats(-1.0, 1.0, allow_nan=False)
twists = st.lists(st.floats(-0.2, 0.2, allow_nan=False), min_size=6, max_size=6).map(np.array)
points = st.tuples(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(0.3, 2.0)).map(np.array)
velocities = st.lists(st.floats(-0.2, 0.2, allow_nan=False), min_size=3, max_size=3).map(np.array)


@given(points)
def test_state_and_position_round_trip(r: np.ndarray) -> None:
    x = pd.state_from_position(r)
    np.testing.assert_allclose(x, [r[0] / r[2], r[1] / r[2], 1.0 / r[2]])
    np.testing.assert_allclose(pd.position_from_state(x), r, rtol=1e-12, atol=1e-12)


def test_state_rejects_points_behind_the_camera() -> None:
    for bad in ([0.1, 0.2, 0.0], [0.1, 0.2, -1.0]):
        try:
            pd.state_from_position(bad)
        except ValueError:
            continue
        raise AssertionError(f"accepted {bad}")


@settings(max_examples=200, deadline=None)
@given(points, twists, velocities)
def test_state_derivative_is_the_derivative_of_eq_2_8_along_eq_2_6(r, u, v_p) -> None:
    """x' of Eq. 2-12 equals d/dt [X/Z, Y/Z, 1/Z] with r' from Eq. 2-6 (central difference)."""
    h = 1e-6
    r_dot = pd.relative_velocity(r, u, v_p)
    numeric = (pd.state_from_position(r + h * r_dot) - pd.state_from_position(r - h * r_dot)) / (2 * h)
    analytic = pd.state_derivative(pd.state_from_position(r), u, v_p)
    np.testing.assert_allclose(analytic, numeric, rtol=1e-6, atol=1e-8)


@settings(max_examples=100, deadline=None)
@given(points, twists)
def test_f_jacobian_matches_finite_differences(r, u) -> None:
    x = pd.state_from_position(r)
    J = pd.f_jacobian(x, u)
    h = 1e-3  # f is quadratic in x, so the central difference is exact up to rounding
    for j in range(3):
        dx = np.zeros(3)
        dx[j] = h
        numeric = (pd.f_terms(x + dx, u) - pd.f_terms(x - dx, u)) / (2 * h)
        np.testing.assert_allclose(J[:, j], numeric, rtol=1e-9, atol=1e-11)


def test_static_point_with_pure_rotation_keeps_its_depth_rate_from_omega_only() -> None:
    """Rotation about the optical axis moves the image, not 1/Z: x3' = (x2 wx - x1 wy) x3 = 0 for wx = wy = 0."""
    x = np.array([0.1, -0.2, 1.25])
    x_dot = pd.state_derivative(x, [0, 0, 0, 0, 0, 0.3])
    np.testing.assert_allclose(x_dot, [-0.2 * 0.3, -0.1 * 0.3, 0.0], atol=1e-15)


def test_unknown_input_is_eq_3_22_when_vpz_is_zero() -> None:
    x = np.array([0.1, -0.2, 1.25])
    np.testing.assert_allclose(pd.unknown_input(x, [0.03, -0.02, 0.0]), [0.03 * 1.25, -0.02 * 1.25, 0.0])


@given(st.lists(points, min_size=1, max_size=5))
def test_project_and_normalise_invert_each_other(rs) -> None:
    K_c = np.array([[560.98, 0.0, 303.9], [0.0, 749.5, 346.0], [0.0, 0.0, 1.0]])
    r = np.array(rs)
    pix = pd.project(K_c, r)
    np.testing.assert_allclose(pix[:, 0], K_c[0, 0] * r[:, 0] / r[:, 2] + K_c[0, 2])
    np.testing.assert_allclose(pd.normalise(K_c, pix), r[:, :2] / r[:, 2:3], atol=1e-12)
