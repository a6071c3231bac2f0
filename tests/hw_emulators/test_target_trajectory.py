"""Target paths and their joint-space references (hw_emulators/control/target_trajectory.py)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from scipy.integrate import quad

from hw_emulators.control.target_trajectory import (
    CirclePath,
    JointTrajectory,
    LinePath,
    RotatingLinePath,
    SpiralPath,
    StaticPath,
)
from hw_emulators.models.two_link import (
    DEFAULT_PARAMETERS,
    TwoLinkParameters,
    end_effector_position,
    end_effector_velocity,
    inverse_kinematics,
    workspace_centre,
)

CENTRE = workspace_centre()
PATHS = {
    "static": StaticPath((0.4, 0.1)),
    "line": LinePath(CENTRE, 0.3, 0.2, 5.0),
    "circle": CirclePath(CENTRE, 0.1, 0.75, 0.4),
    "circle_cw": CirclePath(CENTRE, 0.12, -1.0),
    "spiral": SpiralPath(CENTRE, 0.05, 0.01, 0.8, 1.0),
    "rotating_line": RotatingLinePath(CENTRE, 0.2, 0.1, 6.0, 0.15),
    "rotating_line_resonant": RotatingLinePath(CENTRE, 0.0, 0.05, 2 * math.pi, 1.0),  # w = k
    "rotating_line_antiresonant": RotatingLinePath(CENTRE, 1.0, 0.05, 2 * math.pi, -1.0),  # w = -k
}
TIMES = [0.0, 0.37, 1.0, 2.9, 7.3, 12.0]


def _fd(f, t, h=1e-5):
    plus, minus = np.array(f(t + h)), np.array(f(t - h))
    return (plus - minus) / (2 * h)


@pytest.mark.parametrize("name", list(PATHS))
def test_analytic_velocity_and_acceleration_match_finite_differences(name: str) -> None:
    path = PATHS[name]
    for t in TIMES:
        p, v, a = path.sample(t)
        assert len(p) == len(v) == len(a) == 2
        assert np.allclose(_fd(lambda s: path.sample(s)[0], t), v, atol=1e-8), (name, t)
        assert np.allclose(_fd(lambda s: path.sample(s)[1], t), a, atol=1e-7), (name, t)


@pytest.mark.parametrize("name", ["rotating_line", "rotating_line_resonant", "rotating_line_antiresonant"])
def test_rotating_line_position_is_the_integral_of_its_velocity(name: str) -> None:
    path = PATHS[name]
    p0 = np.array(path.sample(0.0)[0])
    assert np.allclose(p0, path.origin_m, atol=1e-15)
    for t in TIMES[1:]:
        integral = [quad(lambda s, i=i: path.sample(s)[1][i], 0.0, t, epsabs=1e-13, limit=200)[0] for i in range(2)]
        assert np.allclose(np.array(path.sample(t)[0]) - p0, integral, atol=1e-11), t


def test_rotating_line_without_rotation_is_the_line() -> None:
    line = LinePath((0.3, 0.2), 0.4, 0.15, 3.0)
    rot = RotatingLinePath((0.3, 0.2), 0.4, 0.15, 3.0, 0.0)
    for t in TIMES:
        for a, b in zip(line.sample(t), rot.sample(t), strict=True):
            assert a == pytest.approx(b, abs=1e-14)


def test_rotating_line_velocity_turns_at_the_rotation_rate() -> None:
    path = RotatingLinePath((0.0, 0.0), 0.0, 0.1, 4.0, 0.3)
    for t in (0.5, 1.5, 2.5, 5.5):
        _, v, _ = path.sample(t)
        if math.hypot(*v) > 1e-6:
            assert math.remainder(math.atan2(v[1], v[0]) - 0.3 * t, math.pi) == pytest.approx(0.0, abs=1e-12)


def test_shapes_of_the_paths() -> None:
    c = PATHS["circle"]
    for t in TIMES:
        p, v, _ = c.sample(t)
        assert math.dist(p, CENTRE) == pytest.approx(0.1)
        assert math.hypot(*v) == pytest.approx(0.075)
    s = PATHS["spiral"]
    for t in TIMES:
        assert math.dist(s.sample(t)[0], CENTRE) == pytest.approx(0.05 + 0.01 * t)
    line = PATHS["line"]
    assert line.sample(1.25)[0] == pytest.approx((CENTRE[0] + 0.2 * math.cos(0.3), CENTRE[1] + 0.2 * math.sin(0.3)))
    assert PATHS["static"].sample(3.0) == ((0.4, 0.1), (0.0, 0.0), (0.0, 0.0))
    with pytest.raises(ValueError):
        CirclePath(CENTRE, -0.1)
    with pytest.raises(ValueError):
        LinePath(CENTRE, period_s=0.0)
    with pytest.raises(ValueError):
        StaticPath((1.0,))


RAMPED = [n for n in PATHS if n not in ("static",)]


@pytest.mark.parametrize("name", RAMPED)
def test_joint_trajectory_starts_at_rest_at_the_start_point(name: str) -> None:
    path = PATHS[name]
    traj = JointTrajectory(path, ramp_time_s=1.5)
    q, qd, qdd = traj.sample(0.0)
    p0 = path.sample(0.0)[0]
    assert q == pytest.approx(inverse_kinematics(*p0), abs=1e-14)
    assert q == traj.initial_joint_position
    assert qd == (0.0, 0.0) and qdd == (0.0, 0.0)
    assert traj.sample(-1.0) == (q, (0.0, 0.0), (0.0, 0.0))


@pytest.mark.parametrize("name", RAMPED)
def test_joint_trajectory_is_consistent_with_the_kinematics(name: str) -> None:
    params = TwoLinkParameters(base_position_m=(0.1, -0.05, 0.02), base_yaw_rad=0.3)
    path = PATHS[name]
    # the same path relative to the moved base: shift by the base offset, rotate the layout with it
    traj = JointTrajectory(path, params=params, ramp_time_s=1.0, start_time_s=0.2)
    for t in [0.1, 0.25, 0.6, 1.0, 1.19, 1.2, 1.21, 2.0, 4.4, 9.0]:
        q, qd, qdd = traj.sample(t)
        p, v, _ = traj.cartesian(t)
        x, y, z = end_effector_position(q, params)
        assert (x, y) == pytest.approx(p, abs=1e-12) and z == 0.02
        assert end_effector_velocity(q, qd, params)[:2] == pytest.approx(v, abs=1e-12)
        assert np.allclose(_fd(lambda s: traj.sample(s)[0], t, 1e-6), qd, atol=1e-6), t
        assert np.allclose(_fd(lambda s: traj.sample(s)[1], t, 1e-6), qdd, atol=1e-5), t


def test_after_the_ramp_the_reference_is_the_path_delayed_by_half_the_ramp() -> None:
    path = PATHS["circle"]
    traj = JointTrajectory(path, ramp_time_s=2.0)
    for t in (2.0, 3.3, 10.0):
        for a, b in zip(traj.cartesian(t), path.sample(t - 1.0), strict=True):
            assert a == pytest.approx(b, abs=1e-14)
    sigma, sd, sdd = traj.time_scaling(1.0)
    u, ramp = 0.5, 2.0
    assert (sigma, sd, sdd) == pytest.approx(
        (ramp * u**4 * (2.5 - 3 * u + u**2), u**3 * (10 - 15 * u + 6 * u**2), 30 * u**2 * (1 - u) ** 2 / ramp))
    # jerk continuity at both ends of the ramp: sigma'' -> 0
    assert traj.time_scaling(1e-6)[2] == pytest.approx(0.0, abs=1e-9)
    assert traj.time_scaling(2.0 - 1e-6)[2] == pytest.approx(0.0, abs=1e-9)
    no_ramp = JointTrajectory(path, ramp_time_s=0.0)
    assert no_ramp.cartesian(0.7) == path.sample(0.7)


def test_joint_trajectory_keeps_q1_continuous_across_the_branch_cut() -> None:
    """A circle behind the base (around world angle +-pi) must not make q1 jump by 2 pi."""
    path = CirclePath((-0.45, 0.0), 0.1, 1.0)
    traj = JointTrajectory(path, ramp_time_s=0.5)
    last = traj.sample(0.0)[0][0]
    for k in range(1, 800):
        q1 = traj.sample(k * 0.01)[0][0]
        assert abs(q1 - last) < 0.05
        last = q1


def test_joint_trajectory_refuses_paths_outside_the_reach() -> None:
    with pytest.raises(ValueError, match="unreachable"):
        JointTrajectory(StaticPath((1.0, 0.0)))
    traj = JointTrajectory(LinePath(CENTRE, 0.0, 0.4, 4.0), ramp_time_s=0.0)  # 0.45 + 0.4 m > 0.75 m reach
    with pytest.raises(ValueError):
        traj.sample(1.0)
    near_singular = JointTrajectory(StaticPath((DEFAULT_PARAMETERS.reach_m[1] - 1e-5, 0.0)))
    with pytest.raises(ValueError, match="singular"):
        near_singular.sample(0.0)


def test_joint_references_are_bounded_for_thesis_sized_target_speeds() -> None:
    """Below the object speed bound of the configs (0.2 m/s) the joint references stay modest."""
    rng = random.Random(7)
    traj = JointTrajectory(PATHS["circle"])
    for _ in range(200):
        _, qd, qdd = traj.sample(rng.uniform(0.0, 20.0))
        assert max(map(abs, qd)) < 1.0 and max(map(abs, qdd)) < 2.0


def test_compiled_references_match_their_python_source(monkeypatch: pytest.MonkeyPatch) -> None:
    """The paths, the time-scaling, the inverse kinematics and the joint references are numba kernels; with their
    plain-Python originals (``py_func``) every path family gives the same references over a ramp and after it."""
    import hw_emulators.control.target_trajectory as tt
    import hw_emulators.models.two_link as tl

    paths = [StaticPath(CENTRE), LinePath(CENTRE, 0.3, 0.08, 5.0), CirclePath(CENTRE, 0.1, -0.6, 0.2),
             SpiralPath(CENTRE, 0.04, 0.01, 0.7, 1.0), RotatingLinePath(CENTRE, 0.5, 0.1, 6.0, 0.15)]

    def references() -> np.ndarray:
        out = []
        for path in paths:
            traj = JointTrajectory(path, ramp_time_s=1.0, start_time_s=-1.0)
            for t in np.linspace(-1.5, 6.0, 151):
                out.append(sum(traj.sample(float(t)), ()) + sum(traj.cartesian(float(t)), ()))
        return np.array(out)

    compiled = references()
    for module, names in ((tt, ("_sinc", "_line_kernel", "_spiral_kernel", "_rotating_line_kernel", "_path_kernel",
                                "_time_scaling_kernel", "_cartesian_kernel", "_joint_reference_kernel",
                                "_ik_kernel", "_jacobian_kernel", "_jacobian_derivative_kernel")),
                          (tl, ("_ik_kernel", "_jacobian_kernel", "_jacobian_derivative_kernel", "tip_kernel"))):
        for name in names:
            monkeypatch.setattr(module, name, getattr(module, name).py_func)
    np.testing.assert_allclose(compiled, references(), rtol=1e-12, atol=1e-12)
