"""The UIO (Eq. 3-5/3-6) on noise-free closed-form runs of the three Assumption 3.1 scenarios."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from rt_pipeline.core.design.lmi import DesignOptions, design_gains, max_feasible_beta, ultimate_bound
from rt_pipeline.core.design.uio_matrices import nominal_A
from rt_pipeline.core.metrics import time_to_converge
from rt_pipeline.core.model import synthetic as syn
from rt_pipeline.core.observers.interface import ObserverStatus
from rt_pipeline.core.observers.uio import UnknownInputObserver

FRAME_RATE = 30.0
DURATION = 9.0  # the thesis's run length
E1 = np.array([[1.0], [0.0], [0.0]])
E2 = np.array([[0.0], [1.0], [0.0]])
START_IN_CAMERA = np.array([0.05, 0.02, 0.8])
# thesis-sized camera motion: |v_c| = 0.046 m/s, |omega| = 0.070 rad/s
GENERIC_TWIST = ((0.02, 0.04, 0.01), (0.03, -0.02, -0.06))
# a camera that turns only about its optical axis keeps v_pz = 0 for a point on the table
PLANAR_TWIST = ((0.02, 0.04, 0.0), (0.0, 0.0, -0.06))


def design_for(twist, uub: bool = False):
    v, w = twist
    A = nominal_A(v, w)
    beta = 0.5 * max_feasible_beta(A, E1, DesignOptions(beta=0.01, uub=uub))
    design = design_gains(A, E1, DesignOptions(beta=beta, uub=uub))
    assert design.feasible, design.reason
    return design


def scenario(name: str):
    twist = PLANAR_TWIST if name == "spiral" else GENERIC_TWIST
    camera = syn.ConstantTwistCamera(*twist)
    R0, c0 = camera.pose(0.0)
    start = c0 + R0 @ START_IN_CAMERA
    point = {
        "static": lambda: syn.StaticPoint(tuple(start)),
        "line": lambda: syn.CameraAxisLine(tuple(start), 0.03),  # d = v_px x3 exactly
        "spiral": lambda: syn.SpiralPoint((start[0] - 0.02, start[1], start[2]), 0.02, 0.002, 0.0, 0.25),
    }[name]()
    return camera, point, design_for(twist, uub=(name == "spiral"))


def run(camera, point, design, initial_depth_error: float = 0.6, substep: float = 1.0 / 300.0,
        x_hat0=None, hold: str = "linear"):
    times = np.arange(int(DURATION * FRAME_RATE) + 1) / FRAME_RATE
    truth = syn.sample(camera, point, times)
    obs = UnknownInputObserver(design.matrices, substep_s=substep, hold=hold)
    x3_hat0 = 1.0 / (truth.r[0, 2] + initial_depth_error) if x_hat0 is None else x_hat0[2]
    obs.reset(0.0, truth.x[0, :2], x3_hat0)
    twist = syn.twist_function(camera)
    r_hat = np.empty_like(truth.r)
    x_hat = np.empty_like(truth.x)
    r_hat[0], x_hat[0] = obs.position, obs.x_hat
    for k in range(1, times.size):
        status = obs.update(times[k], truth.x[k, :2], twist)
        assert status == ObserverStatus.OK, status
        r_hat[k], x_hat[k] = obs.position, obs.x_hat
    return truth, r_hat, x_hat


def convergence_times(name: str) -> dict[str, float]:
    """Time to 5 cm and to 1 cm (stays below to the end) for a scenario; used by the tests and the notes."""
    camera, point, design = scenario(name)
    truth, r_hat, _ = run(camera, point, design)
    err = np.linalg.norm(r_hat - truth.r, axis=1)
    return {"5cm": time_to_converge(truth.t, err, 0.05), "2cm": time_to_converge(truth.t, err, 0.02),
            "1cm": time_to_converge(truth.t, err, 0.01), "final": float(err[-1]), "initial": float(err[0])}


@pytest.mark.parametrize("name", ["static", "line"])
def test_converges_below_2cm_within_the_run_and_keeps_falling(name: str) -> None:
    camera, point, design = scenario(name)
    truth, r_hat, _ = run(camera, point, design)
    err = np.linalg.norm(r_hat - truth.r, axis=1)
    assert err[0] == pytest.approx(0.6, abs=0.02)  # the thesis's initial depth error
    t2 = time_to_converge(truth.t, err, 0.02)
    assert t2 < DURATION, f"{name}: not below 2 cm by {DURATION} s (final error {err[-1]:.4f} m)"
    # keeps falling: each later second ends lower than the one before, from 3 s on
    per_second = [err[int(s * FRAME_RATE)] for s in range(3, 10)]
    assert all(b < a for a, b in itertools.pairwise(per_second)), per_second
    assert err[-1] < 0.25 * err[int(5 * FRAME_RATE)]


def test_the_spiral_stays_inside_the_ultimate_bound_of_theorem_3_2() -> None:
    camera, point, design = scenario("spiral")
    truth, _r_hat, x_hat = run(camera, point, design)
    e = np.linalg.norm(x_hat - truth.x, axis=1)  # the theorem bounds e in x = [X/Z, Y/Z, 1/Z]
    d2 = truth.v_p[:, 1] * truth.x[:, 2]  # v_py x3, the part of d that D = e1 does not take
    assert np.max(np.abs(truth.v_p[:, 2])) < 1e-12  # Assumption 3.1: v_pz = 0
    bound = ultimate_bound(design, E2, float(np.max(np.abs(d2))))
    envelope = bound.bound(truth.t, e[0])
    assert np.all(e <= envelope), float(np.max(e - envelope))
    tail = truth.t >= 6.0
    assert np.max(e[tail]) <= bound.epsilon
    # and the error really is driven by the disturbance: without it (static point) it is far smaller
    static_truth, _, static_x_hat = run(camera, syn.StaticPoint(tuple(point.position(0.0, camera))), design)
    assert np.max(np.linalg.norm(static_x_hat - static_truth.x, axis=1)[tail]) < np.max(e[tail])


def test_zero_initial_error_stays_zero_for_a_moving_point() -> None:
    """M D = 0 decouples d = v_px x3: started on the truth, the estimate never leaves it.

    What is left is the error of interpolating y linearly between frames (O(frame period^2)), under 1 um here,
    while the point travels 0.27 m along the camera's x axis.
    """
    camera, point, design = scenario("line")
    times = np.array([0.0])
    x0 = syn.sample(camera, point, times).x[0]
    truth, r_hat, _ = run(camera, point, design, x_hat0=x0)
    assert np.max(np.abs(r_hat - truth.r)) < 2e-6


def test_rk4_is_fourth_order_in_the_substep() -> None:
    camera, point, design = scenario("static")
    _, ref, _ = run(camera, point, design, substep=1.0 / 2400.0)
    errors = []
    for substep in (1.0 / 60.0, 1.0 / 120.0):
        _, r_hat, _ = run(camera, point, design, substep=substep)
        errors.append(np.max(np.abs(r_hat - ref)))
    order = math.log2(errors[0] / errors[1])
    assert 3.5 < order < 4.5, (errors, order)


def test_velocity_is_asked_for_at_the_rk4_stage_times() -> None:
    _, _, design = scenario("static")
    obs = UnknownInputObserver(design.matrices, substep_s=0.01)
    obs.reset(1.0, (0.0, 0.0), 1.0)
    asked: list[float] = []

    def velocity(t: float):
        asked.append(t)
        return (0.01, 0.05, 0.0, 0.0, 0.0, -0.05)

    assert obs.update(1.0 + 1.0 / 30.0, (0.001, -0.002), velocity) == ObserverStatus.OK
    n = math.ceil((1.0 / 30.0) / 0.01)
    h = (1.0 / 30.0) / n
    expected = [1.0] + [1.0 + (i + 0.5) * h for i in range(n) for _ in (0,)]
    stage_times = sorted(set(np.round(asked, 12)))
    assert stage_times == sorted(set(np.round(expected + [1.0 + (i + 1) * h for i in range(n)], 12)))
    assert obs.steps == n


def test_status_codes_and_state_on_bad_input() -> None:
    _, _, design = scenario("static")
    obs = UnknownInputObserver(design.matrices)
    u = (0.01, 0.05, 0.0, 0.0, 0.0, -0.05)
    assert obs.update(0.1, (0.0, 0.0), u) == ObserverStatus.NOT_INITIALISED
    obs.reset(0.0, (0.01, 0.02), 1.0)
    assert obs.update(0.0, (0.0, 0.0), u) == ObserverStatus.TIME_NOT_INCREASING
    assert obs.update(0.1, (math.nan, 0.0), u) == ObserverStatus.NON_FINITE
    assert obs.x_hat == (0.01, 0.02, 1.0) and obs.t == 0.0  # nothing moved
    assert obs.update(0.1, (0.01, 0.02), u) == ObserverStatus.OK
    with pytest.raises(ValueError):
        obs.reset(0.0, (0.0, 0.0), -1.0)
    with pytest.raises(ValueError):
        UnknownInputObserver(design.matrices, substep_s=0.0)


def test_depth_clamp_keeps_the_estimate_inside_assumption_2_3() -> None:
    _, _, design = scenario("static")
    obs = UnknownInputObserver(design.matrices, x3_limits=(0.5, 3.0))
    obs.reset(0.0, (0.0, 0.0), 1.0)
    status = obs.update(1.0 / 30.0, (0.0, 0.3), (0.0, 0.0, 0.0, 0.0, 0.0, 0.0))  # a 0.3 jump in y2 kicks x3_hat
    assert status in (ObserverStatus.OK, ObserverStatus.DEPTH_CLAMPED)
    assert 0.5 <= obs.x_hat[2] <= 3.0


def test_zoh_and_linear_hold_agree_as_frames_get_faster() -> None:
    camera, point, design = scenario("static")
    _, lin, _ = run(camera, point, design, hold="linear")
    _, zoh, _ = run(camera, point, design, hold="zoh")
    gap = np.max(np.abs(lin - zoh))
    assert 1e-6 < gap < 0.01  # different (the hold matters), but both integrate the same observer
