"""The EKF on x = [X/Z, Y/Z, 1/Z]: Jacobians, convergence on the closed-form scenarios with noise, NEES consistency
on a static target, the random-walk target model on a moving one, and the UIO's interface."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
import scipy.linalg
from closed_form import measurements, run_estimator, scenario
from scipy.stats import chi2

from rt_pipeline.core.metrics import rms_per_axis, time_to_converge
from rt_pipeline.core.model.perspective import (
    model_derivative,
    model_jacobians,
    pixel_to_normalised_covariance,
    state_derivative,
)
from rt_pipeline.core.observers.ekf import EKFOptions, ExtendedKalmanFilter, expm, target_axes_from_D
from rt_pipeline.core.observers.interface import ObserverStatus
from rt_pipeline.experiment.config import load_config
from rt_pipeline.experiment.estimators import make_estimator
from rt_pipeline.launch.closed_form import run_synthetic


# -- the model -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n_states, rotate", [(3, False), (6, False), (6, True)])
def test_jacobians_match_finite_differences(n_states: int, rotate: bool) -> None:
    rng = np.random.default_rng(n_states + rotate)
    for _ in range(20):
        s = np.concatenate([rng.uniform(-0.5, 0.5, 2), rng.uniform(0.5, 3.0, 1), rng.uniform(-0.1, 0.1, 3)])[:n_states]
        u = np.concatenate([rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.12, 0.12, 3)])
        F, Gu = model_jacobians(s, u, rotate)
        h = 1e-6
        F_fd = np.column_stack([(model_derivative(s + h * e, u, rotate) - model_derivative(s - h * e, u, rotate))
                                / (2 * h) for e in np.eye(n_states)])
        G_fd = np.column_stack([(model_derivative(s, u + h * e, rotate) - model_derivative(s, u - h * e, rotate))
                                / (2 * h) for e in np.eye(6)])
        np.testing.assert_allclose(F, F_fd, rtol=0, atol=1e-8)
        np.testing.assert_allclose(Gu, G_fd, rtol=0, atol=1e-8)


def test_model_is_eq_2_12_with_the_object_velocity_terms() -> None:
    rng = np.random.default_rng(4)
    for _ in range(10):
        x = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(0.5, 3.0)])
        u = rng.uniform(-0.1, 0.1, 6)
        v_p = rng.uniform(-0.1, 0.1, 3)
        assert model_derivative(np.concatenate([x, v_p]), u)[:3] == pytest.approx(state_derivative(x, u, v_p))
        assert model_derivative(x, u) == pytest.approx(state_derivative(x, u))
        # in the world-random-walk variant a constant world velocity rotates in C: v_p' = -omega x v_p
        assert model_derivative(np.concatenate([x, v_p]), u, True)[3:] == pytest.approx(-np.cross(u[3:], v_p))


def test_expm_matches_scipy() -> None:
    rng = np.random.default_rng(9)
    for scale in (1e-3, 0.1, 1.0, 20.0):
        a = scale * rng.standard_normal((6, 6))
        reference = scipy.linalg.expm(a)
        np.testing.assert_allclose(expm(a), reference, rtol=1e-11, atol=1e-12 * np.linalg.norm(reference))


def test_measurement_noise_is_pixel_noise_through_kc() -> None:
    K_c = load_config("exp1_set1").camera.K_c
    R = pixel_to_normalised_covariance(0.3, K_c)
    np.testing.assert_allclose(R, np.diag([(0.3 / K_c[0][0]) ** 2, (0.3 / K_c[1][1]) ** 2]), rtol=1e-12)


# -- behaviour on the closed-form scenarios ------------------------------------------------------------------
def test_converges_on_the_static_scenario_faster_than_the_uio_and_as_accurately() -> None:
    """exp1_set1 as run_synthetic runs it (K_c mismatch, 0.3 px noise, seed 0): the EKF uses every frame's
    parallax at once instead of the UIO's fixed rate Y32 * v_cy."""
    cfg, truth = scenario("exp1_set1")
    y = measurements(cfg, truth, seed=0)
    ekf = ExtendedKalmanFilter(EKFOptions(K_c=cfg.camera.K_c), 1.0 / cfg.camera.frame_rate_hz)
    r_hat, _ = run_estimator(ekf, truth.t, y, cfg.camera_motion.twist, 1.0 / cfg.observer.initial_depth_m)
    err = np.linalg.norm(r_hat - truth.r, axis=1)
    assert err[0] == pytest.approx(0.6, abs=0.02)
    uio = run_synthetic(cfg, make_estimator(cfg, "lmi"), seed=0)
    assert np.allclose(uio.r_true, truth.r)
    t5_ekf, t5_uio = time_to_converge(truth.t, err, 0.05), uio.time_to(0.05)
    assert t5_ekf < 1.0 and t5_ekf < 0.3 * t5_uio
    rms = rms_per_axis(truth.t, r_hat - truth.r, cfg.experiment.settle_s)
    assert rms[2] < uio.rms_m[2] and rms[1] < uio.rms_m[1]
    assert np.max(rms) < 0.02  # what is left is mostly the K_c mismatch (cy off by 14.5 px: 1.5 cm in Y)


@pytest.mark.parametrize("name", ["exp1_set2", "exp1_set3", "exp1_set4"])
def test_without_the_intrinsics_error_it_converges_to_millimetres(name: str) -> None:
    cfg, truth = scenario(name)
    y = measurements(cfg, truth, seed=1, mismatch=False)
    ekf = ExtendedKalmanFilter(EKFOptions(K_c=cfg.camera.K_c), 1.0 / cfg.camera.frame_rate_hz)
    r_hat, _ = run_estimator(ekf, truth.t, y, cfg.camera_motion.twist, 1.0 / cfg.observer.initial_depth_m)
    err = np.linalg.norm(r_hat - truth.r, axis=1)
    assert time_to_converge(truth.t, err, 0.01) < 2.0
    assert np.max(rms_per_axis(truth.t, r_hat - truth.r, cfg.experiment.settle_s)) < 0.002


def test_nees_is_consistent_on_a_static_target() -> None:
    """16 seeded runs of exp1_set1's geometry with pixel noise and camera-velocity noise (held per frame), the
    filter's intrinsics exact, the initial depth drawn from the filter's own prior: the run-averaged NEES stays
    inside the two-sided 99 % chi-square band of 3 x 16 degrees of freedom at nearly every frame."""
    cfg, truth = scenario("exp1_set1")
    n_runs, sigma_v, sigma_w = 16, 0.002, 0.002
    options = EKFOptions(K_c=cfg.camera.K_c, velocity_noise_mps=sigma_v, angular_velocity_noise_radps=sigma_w,
                         initial_x3_sigma=0.3)
    u_true = np.array(cfg.camera_motion.twist(0.0))
    nees = np.empty((n_runs, truth.t.size))
    for run in range(n_runs):
        rng = np.random.default_rng(100 + run)
        y = measurements(cfg, truth, seed=200 + run, mismatch=False)
        noisy = u_true + np.hstack([sigma_v * rng.standard_normal((truth.t.size, 3)),
                                    sigma_w * rng.standard_normal((truth.t.size, 3))])

        def velocity(t: float, noisy=noisy) -> tuple[float, ...]:  # the sample of the frame interval t is in
            return tuple(noisy[min(int(t * 30.0 + 1e-9), truth.t.size - 1)])

        ekf = ExtendedKalmanFilter(options, 1.0 / 30.0)
        _, nees[run] = run_estimator(ekf, truth.t, y, velocity, truth.x[0, 2] + 0.3 * rng.standard_normal(),
                                     truth_x=truth.x)
    mean = nees[:, 1:].mean(axis=0)
    lo, hi = chi2.ppf(0.005, 3 * n_runs) / n_runs, chi2.ppf(0.995, 3 * n_runs) / n_runs
    assert np.mean((mean < lo) | (mean > hi)) < 0.05
    assert 2.0 < mean.mean() < 4.0


def test_random_walk_target_model_tracks_a_moving_target() -> None:
    """exp2_set1: the target moves back and forth along the camera's x axis (0.07 m/s peak). With the target
    velocity as a random walk along the axis D admits the error stays at the intrinsics-error level and v_px is
    estimated; the static model diverges."""
    cfg, truth = scenario("exp2_set1")
    q, sigma0 = target_axes_from_D(cfg.observer.D, 1e-3, 0.1)
    assert q == (1e-3, 0.0, 0.0)
    walk = EKFOptions(K_c=cfg.camera.K_c, target_model="random_walk", q_target=q,
                      initial_target_velocity_sigma_mps=sigma0)
    y = measurements(cfg, truth, seed=0)
    after = truth.t >= 3.0
    ekf = ExtendedKalmanFilter(walk, 1.0 / 30.0)
    v_est = []
    ekf.reset(0.0, y[0], 1.0 / cfg.observer.initial_depth_m)
    r_hat = np.full_like(truth.r, np.nan)
    for k in range(1, truth.t.size):
        assert ekf.update(truth.t[k], y[k], cfg.camera_motion.twist) == ObserverStatus.OK
        r_hat[k] = ekf.position
        v_est.append(ekf.target_velocity)
    err = np.linalg.norm(r_hat - truth.r, axis=1)
    assert np.max(err[after]) < 0.04
    v_err = np.array(v_est)[after[1:], 0] - truth.v_p[after, 0]
    assert np.sqrt(np.mean(v_err**2)) < 0.01
    static = ExtendedKalmanFilter(EKFOptions(K_c=cfg.camera.K_c), 1.0 / 30.0)
    r_static, _ = run_estimator(static, truth.t, y, cfg.camera_motion.twist, 1.0 / cfg.observer.initial_depth_m)
    assert np.nanmax(np.linalg.norm(r_static - truth.r, axis=1)[after]) > 0.2


def test_random_walk_model_stays_consistent_on_the_moving_target() -> None:
    """Without the intrinsics error, 8 seeds: the NEES of [x, v_px] (the states the model lets move) stays bounded
    and near its 4 degrees of freedom although the target's real motion is a sinusoid, not a random walk."""
    cfg, truth = scenario("exp2_set1")
    q, sigma0 = target_axes_from_D(cfg.observer.D, 1e-3, 0.1)
    options = EKFOptions(K_c=cfg.camera.K_c, target_model="random_walk", q_target=q,
                         initial_target_velocity_sigma_mps=sigma0)
    idx = [0, 1, 2, 3]
    values = []
    for seed in range(8):
        y = measurements(cfg, truth, seed=seed, mismatch=False)
        ekf = ExtendedKalmanFilter(options, 1.0 / 30.0)
        ekf.reset(0.0, y[0], 1.0 / cfg.observer.initial_depth_m)
        for k in range(1, truth.t.size):
            ekf.update(truth.t[k], y[k], cfg.camera_motion.twist)
            e = np.array([*ekf.x_hat, ekf.target_velocity[0]]) - np.array([*truth.x[k], truth.v_p[k, 0]])
            values.append(e @ np.linalg.solve(ekf.covariance[np.ix_(idx, idx)], e))
    values = np.array(values).reshape(8, -1)[:, 30:]
    assert np.all(np.isfinite(values))
    assert values.mean() < 8.0 and values.mean(axis=0).max() < 16.0


# -- the real-time component ---------------------------------------------------------------------------------
def test_status_codes_and_state_on_bad_input() -> None:
    ekf = ExtendedKalmanFilter(EKFOptions(), 1.0 / 30.0)
    u = (0.01, 0.05, 0.0, 0.0, 0.0, -0.05)
    assert ekf.update(0.1, (0.0, 0.0), u) == ObserverStatus.NOT_INITIALISED
    ekf.reset(0.0, (0.01, 0.02), 1.0)
    P0 = ekf.covariance.copy()
    assert ekf.update(0.0, (0.0, 0.0), u) == ObserverStatus.TIME_NOT_INCREASING
    assert ekf.update(0.1, (math.nan, 0.0), u) == ObserverStatus.NON_FINITE
    assert ekf.x_hat == (0.01, 0.02, 1.0) and ekf.t == 0.0 and np.array_equal(ekf.covariance, P0)
    assert ekf.update(0.1, (0.01, 0.02), u) == ObserverStatus.OK
    with pytest.raises(ValueError):
        ekf.covariance[0, 0] = 1.0  # read-only view
    with pytest.raises(ValueError):
        ekf.reset(0.0, (0.0, 0.0), -1.0)
    with pytest.raises(ValueError):
        ExtendedKalmanFilter(EKFOptions(), 0.0)
    with pytest.raises(ValueError):
        EKFOptions(target_model="constant_velocity")
    with pytest.raises(ValueError):
        EKFOptions(pixel_noise_px=0.0)


def test_depth_clamp_and_position() -> None:
    ekf = ExtendedKalmanFilter(EKFOptions(x3_limits=(0.5, 3.0), initial_x3_sigma=5.0), 1.0 / 30.0)
    ekf.reset(0.0, (0.0, 0.0), 1.0)
    status = ekf.update(1.0 / 30.0, (0.0, 0.05), (0.0, 0.2, 0.0, 0.0, 0.0, 0.0))  # a jump in y2 kicks x3
    assert status == ObserverStatus.DEPTH_CLAMPED
    assert 0.5 <= ekf.x_hat[2] <= 3.0
    _, y_m, z_m = ekf.position
    assert z_m == pytest.approx(1.0 / ekf.x_hat[2]) and y_m == pytest.approx(ekf.x_hat[1] * z_m)
    assert ekf.position_covariance().shape == (3, 3)


def test_velocity_is_asked_for_at_the_rk4_stage_times() -> None:
    ekf = ExtendedKalmanFilter(EKFOptions(substep_s=0.01), 1.0 / 30.0)
    ekf.reset(1.0, (0.0, 0.0), 1.0)
    asked: list[float] = []

    def velocity(t: float):
        asked.append(t)
        return (0.01, 0.05, 0.0, 0.0, 0.0, -0.05)

    assert ekf.update(1.0 + 1.0 / 30.0, (0.001, -0.002), velocity) == ObserverStatus.OK
    n = math.ceil((1.0 / 30.0) / 0.01)
    h = (1.0 / 30.0) / n
    expected = {round(1.0 + i * h / 2, 12) for i in range(2 * n + 1)}  # the substep ends and midpoints
    assert set(np.round(asked, 12)) == expected
    assert ekf.steps == n


def test_integration_is_converged_at_the_default_substep() -> None:
    cfg, truth = scenario("exp1_set1", n_frames=91)
    y = measurements(cfg, truth, seed=3)
    out = []
    for substep in (1.0 / 60.0, 1.0 / 600.0):
        ekf = ExtendedKalmanFilter(EKFOptions(substep_s=substep), 1.0 / 30.0)
        out.append(run_estimator(ekf, truth.t, y, cfg.camera_motion.twist, 0.7)[0])
    assert np.max(np.abs(out[0] - out[1])) < 1e-6


def test_update_allocates_little_and_is_fast() -> None:
    ekf = ExtendedKalmanFilter(EKFOptions(target_model="random_walk"), 1.0 / 30.0)
    ekf.reset(0.0, (0.05, 0.1), 0.8)
    u = (0.01, 0.05, 0.0, 0.0, 0.0, -0.05)
    for k in range(1, 11):
        ekf.update(k / 30.0, (0.05, 0.1), u)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for k in range(11, 311):
        ekf.update(k / 30.0, (0.05, 0.1), u)
    peak = tracemalloc.get_traced_memory()[1]
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    assert peak < 32_000, peak  # small temporaries only (a 12x12 float matrix is 1.2 kB)
    assert sum(s.size_diff for s in after.compare_to(before, "filename")) < 4_000
    assert ekf.updates == 310 and 0 < ekf.last_update_ns <= ekf.max_update_ns
