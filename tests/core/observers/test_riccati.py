"""The Riccati UIO: a UIO at every gain (Eq. 3-8/3-9), the Riccati step against its closed form and the algebraic
Riccati equation, convergence on the closed-form scenarios with a moving target it is not told about, a
covariance consistent with the errors it makes, and the restart."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from closed_form import measurements, run_estimator, scenario
from scipy.stats import chi2

from rt_pipeline.core.design.uio_matrices import C_IMAGE, check_identities, observer_matrices
from rt_pipeline.core.metrics import rms_per_axis
from rt_pipeline.core.model.perspective import pixel_to_normalised_covariance
from rt_pipeline.core.observers.ekf import EKFOptions, ExtendedKalmanFilter
from rt_pipeline.core.observers.interface import ObserverStatus
from rt_pipeline.core.observers.riccati import RiccatiGains, RiccatiOptions, decoupled_channels, riccati_matrices
from rt_pipeline.core.observers.uio import UnknownInputObserver
from rt_pipeline.experiment.config import load_config
from rt_pipeline.experiment.estimators import decoupled_D, make_estimator

E1, E2 = [[1.0], [0.0], [0.0]], [[0.0], [1.0], [0.0]]


def riccati_uio(D, opts: RiccatiOptions, substep_s: float = 1.0 / 300.0, x3_limits=None) -> UnknownInputObserver:
    return UnknownInputObserver(RiccatiGains(D, opts, substep_s), substep_s=substep_s, x3_limits=x3_limits)


def options(cfg, **kw) -> RiccatiOptions:
    return RiccatiOptions(pixel_noise_px=cfg.camera.pixel_noise_px, K_c=cfg.camera.K_c,
                          frame_interval_s=1.0 / cfg.camera.frame_rate_hz, **kw)


# -- structure ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("D, channels", [(E1, (1, 0)), (E2, (0, 1)), ([[-2.0], [0.0], [0.0]], (1, 0))])
def test_the_matrices_are_a_uio_at_every_gain(D, channels) -> None:
    assert decoupled_channels(D) == channels
    j = channels[1]
    rng = np.random.default_rng(4)
    for _ in range(10):
        k_i, k_3 = rng.uniform(0.0, 40.0), rng.uniform(-20.0, 20.0)
        m = riccati_matrices(D, k_i, k_3)
        assert check_identities(m).ok()  # M D = 0 (Eq. 3-9), N M + L C - M A = 0 (Eq. 3-8)
        expected_E = np.zeros((3, 2))
        expected_E[j, j] = -1.0  # E = -D (CD)^+: y_j taken as measured, no derivative of y_i
        np.testing.assert_allclose(m.E, expected_E, atol=1e-15)
        # the observer's per-frame N, L are Eq. 3-6's for the gain it holds
        obs = riccati_uio(D, options(load_config("exp1_set1")))
        obs.gains._Rc = 1.0
        obs.gains.P = (k_i, k_3, 1.0)
        obs.gains._set_gain()
        ref = observer_matrices(np.zeros((3, 3)), C_IMAGE, D, _gain_matrix(channels, k_i, k_3), np.zeros((3, 2)))
        N, L, _ = obs.gains.at((0.0,) * 6)
        np.testing.assert_allclose(N, ref.N, atol=1e-12)
        np.testing.assert_allclose(L, ref.L, atol=1e-12)


def _gain_matrix(channels, k_i: float, k_3: float) -> np.ndarray:
    i, j = channels
    K = np.zeros((3, 2))
    K[i, i], K[2, i], K[j, j] = k_i, k_3, 30.0
    return K


@pytest.mark.parametrize("D", [[[1.0], [1.0], [0.0]], [[0.0], [0.0], [1.0]], [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]])
def test_a_D_without_one_decoupled_channel_is_refused_with_its_value(D) -> None:
    with pytest.raises(ValueError, match="D = e1 or e2"):
        decoupled_channels(D)


def test_options_are_validated() -> None:
    cfg = load_config("exp1_set1")
    with pytest.raises(ValueError, match="pixel_noise_px"):
        options(cfg).__class__(pixel_noise_px=0.0, K_c=cfg.camera.K_c, frame_interval_s=1 / 30)
    with pytest.raises(ValueError, match="velocity_noise_mps"):
        options(cfg, velocity_noise_mps=-1.0)


# -- the Riccati step ---------------------------------------------------------------------------------------
def test_the_riccati_step_follows_the_closed_form_without_dynamics() -> None:
    """F = 0, Q = 0: p11' = -p11^2 / Rc, so p11(t) = p0 / (1 + p0 t / Rc); p12 stays 0 and p22 constant."""
    obs = riccati_uio(E1, options(load_config("exp1_set1")))
    p0, rc = obs.gains.P[0], obs.gains._Rc
    for k in range(1, 31):
        obs.gains._propagate(1.0 / 30.0, (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        t = k / 30.0
        assert obs.gains.P[0] == pytest.approx(p0 / (1.0 + p0 * t / rc), rel=1e-7)
        assert obs.gains.P[1] == 0.0 and obs.gains.P[2] == 0.5**2


def test_the_riccati_step_settles_on_the_algebraic_riccati_solution() -> None:
    """A seeded sweep of constant (F, Q), stable and unstable: P stays positive definite on the way and ends on
    the stabilising solution of the algebraic Riccati equation F P + P F' + Q - P H' H P / Rc = 0."""
    rng = np.random.default_rng(11)
    for _ in range(8):
        obs = riccati_uio(E1, options(load_config("exp1_set1")))
        F = rng.uniform(-1.0, 1.0, (2, 2))
        G = rng.standard_normal((2, 2)) * np.array([[1e-4], [1e-2]])
        Q = G @ G.T
        for _ in range(30 * 120):
            obs.gains._propagate(1.0 / 30.0, tuple(F.ravel()), (Q[0, 0], Q[0, 1], Q[1, 1]))
            p11, p12, p22 = obs.gains.P
            assert p11 > 0.0 and p11 * p22 > p12 * p12
        P = scipy.linalg.solve_continuous_are(F.T, np.array([[1.0], [0.0]]), Q, np.array([[obs.gains._Rc]]))
        np.testing.assert_allclose(obs.gains.P, (P[0, 0], P[0, 1], P[1, 1]), rtol=1e-3, atol=1e-14)


def test_a_stiff_start_keeps_P_positive_definite_and_on_the_fine_step_solution() -> None:
    """A fast camera (f12 = 5 1/s) at the start (p22 = 0.25): (R1) is stiff there (rate sqrt(f12^2 p22 / Rc), 3e4
    1/s here), too stiff for a Runge-Kutta step of 1/300 s; the split step stays positive definite and near a
    reference with steps 300 times shorter."""
    cfg = load_config("exp1_set1")
    coarse = riccati_uio(E1, options(cfg))
    fine = riccati_uio(E1, options(cfg), substep_s=1.0 / 90_000.0)
    for _ in range(30):
        for obs in (coarse, fine):
            obs.gains._propagate(1.0 / 30.0, (0.0, 5.0, 0.0, 0.0), (1e-10, 0.0, 1e-8))
        p11, p12, p22 = coarse.gains.P
        assert p11 > 0.0 and p11 * p22 > p12 * p12
        np.testing.assert_allclose(coarse.gains.P, fine.gains.P, rtol=2e-2)


# -- behaviour on the closed-form scenarios ------------------------------------------------------------------
@pytest.mark.parametrize("name", ["exp1_set1", "exp1_set2", "exp1_set3", "exp1_set4", "exp2_set1", "exp2_set2"])
def test_without_the_intrinsics_error_it_converges_to_millimetres(name: str) -> None:
    """Every set's motion in closed form, 0.3 px of noise, exact intrinsics; on exp2 the target moves along D and
    the observer is not told."""
    cfg, truth = scenario(name)
    y = measurements(cfg, truth, seed=1, mismatch=False)
    obs = riccati_uio(cfg.observer.D, options(cfg), x3_limits=cfg.bounds.x3)
    r_hat, _ = run_estimator(obs, truth.t, y, cfg.camera_motion.twist, 1.0 / cfg.observer.initial_depth_m)
    err = np.linalg.norm(r_hat - truth.r, axis=1)
    assert err[0] > 0.5 and np.max(err[truth.t >= 1.0]) < 0.02
    assert np.max(rms_per_axis(truth.t, r_hat - truth.r, cfg.experiment.settle_s)) < 0.003


def test_the_target_it_is_not_told_about_throws_off_a_static_kalman_filter_but_not_it() -> None:
    cfg, truth = scenario("exp2_set1")
    y = measurements(cfg, truth, seed=2)
    after = truth.t >= 3.0
    obs = riccati_uio(cfg.observer.D, options(cfg), x3_limits=cfg.bounds.x3)
    r_hat, _ = run_estimator(obs, truth.t, y, cfg.camera_motion.twist, 1.0 / cfg.observer.initial_depth_m)
    static = ExtendedKalmanFilter(EKFOptions(K_c=cfg.camera.K_c), 1.0 / 30.0)
    r_static, _ = run_estimator(static, truth.t, y, cfg.camera_motion.twist, 1.0 / cfg.observer.initial_depth_m)
    assert np.max(np.linalg.norm(r_hat - truth.r, axis=1)[after]) < 0.04
    assert np.nanmax(np.linalg.norm(r_static - truth.r, axis=1)[after]) > 0.2


def test_its_covariance_is_consistent_with_its_errors() -> None:
    """16 seeded runs of exp1_set4's geometry (time-varying velocities) with exact intrinsics, the initial depth
    drawn from the observer's prior: the run-averaged NEES of [x_i, x3] stays inside the two-sided 99 %
    chi-square band of 2 x 16 degrees of freedom at nearly every frame."""
    cfg, truth = scenario("exp1_set4")
    n_runs, sigma = 16, 0.3
    i, _ = decoupled_channels(cfg.observer.D)
    nees = np.empty((n_runs, truth.t.size - 1))
    for run in range(n_runs):
        rng = np.random.default_rng(300 + run)
        y = measurements(cfg, truth, seed=400 + run, mismatch=False)
        obs = riccati_uio(cfg.observer.D, options(cfg, initial_x3_sigma=sigma))
        obs.reset(0.0, y[0], truth.x[0, 2] + sigma * rng.standard_normal())
        for k in range(1, truth.t.size):
            assert obs.update(float(truth.t[k]), (float(y[k, 0]), float(y[k, 1])), cfg.camera_motion.twist) >= 0
            e = np.array([obs.x_hat[i] - truth.x[k, i], obs.x_hat[2] - truth.x[k, 2]])
            p11, p12, p22 = obs.gains.P
            nees[run, k - 1] = e @ np.linalg.solve(np.array([[p11, p12], [p12, p22]]), e)
    mean = nees.mean(axis=0)
    lo, hi = chi2.ppf(0.005, 2 * n_runs) / n_runs, chi2.ppf(0.995, 2 * n_runs) / n_runs
    assert np.mean((mean < lo) | (mean > hi)) < 0.05
    assert 1.0 < mean.mean() < 3.0


def test_its_gain_falls_as_it_learns_the_depth() -> None:
    cfg, truth = scenario("exp1_set1")
    y = measurements(cfg, truth, seed=3, mismatch=False)
    obs = riccati_uio(cfg.observer.D, options(cfg))
    obs.reset(0.0, y[0], 1.0 / cfg.observer.initial_depth_m)
    gains, p22 = [], []
    for k in range(1, truth.t.size):
        obs.update(float(truth.t[k]), (float(y[k, 0]), float(y[k, 1])), cfg.camera_motion.twist)
        gains.append(abs(obs.gains.gain[1]))
        p22.append(obs.gains.P[2])
    gains, p22 = np.array(gains), np.array(p22)
    assert np.all(np.diff(p22) < 0)  # a static point, constant velocities: the depth is only ever learnt
    peak = int(np.argmax(gains))
    assert peak < 30 and gains[-1] < 0.1 * gains[peak]


def test_a_restart_keeps_what_it_learnt_of_the_depth() -> None:
    cfg, truth = scenario("exp1_set1", n_frames=61)
    y = measurements(cfg, truth, seed=5, mismatch=False)
    obs = riccati_uio(cfg.observer.D, options(cfg))
    obs.reset(0.0, y[0], 0.7)
    for k in range(1, 61):
        obs.update(float(truth.t[k]), tuple(y[k]), cfg.camera_motion.twist)
    p22 = obs.gains.P[2]
    assert p22 < 0.1 * 0.5**2
    obs.reset(2.5, y[60], obs.x_hat[2])  # after a gap
    R = pixel_to_normalised_covariance(cfg.camera.pixel_noise_px, cfg.camera.K_c)
    assert (R[1, 1], 0.0, p22) == obs.gains.P
    assert obs.x_hat[1] == y[60][1]
    assert obs.update(2.5, tuple(y[60]), cfg.camera_motion.twist) == ObserverStatus.TIME_NOT_INCREASING
    assert obs.update(2.6, (math.nan, 0.0), cfg.camera_motion.twist) == ObserverStatus.NON_FINITE
    assert obs.gains.P[2] == p22  # a refused update leaves the covariance alone


@pytest.mark.parametrize("name", ["exp1_set1", "exp1_set4", "exp2_set3"])
def test_every_set_builds_it(name: str) -> None:
    cfg = load_config(name)
    obs = make_estimator(cfg, "riccati")
    assert isinstance(obs.gains, RiccatiGains)
    assert obs.gains.decoupled == decoupled_channels(decoupled_D(cfg))[1]
