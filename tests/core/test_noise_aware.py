"""Noise-aware gain design: certified decay of the real error dynamics, certified noise gain, the trade-off, and
the Lyapunov covariance against Monte-Carlo runs of the linearised error and of the UIO itself."""

from __future__ import annotations

import itertools
import math
from functools import cache

import numpy as np
import pytest
import scipy.linalg

from rt_pipeline.config import load_config
from rt_pipeline.core import synthetic as syn
from rt_pipeline.core.noise_aware import (
    NoiseAwareOptions,
    NoiseModel,
    OperatingPoint,
    OperatingRegion,
    design_noise_aware,
    evaluate_gains,
    linearised_error,
    max_certified_error_rate,
    noise_covariance,
    pareto_front,
    remainder_bound,
    solve_continuous_lyapunov,
    solve_discrete_lyapunov,
    thesis_structure_Y,
    verify_design,
)
from rt_pipeline.core.perspective import f_jacobian, normalise, project, state_from_position
from rt_pipeline.core.uio import ObserverStatus, UnknownInputObserver
from rt_pipeline.core.uio_matrices import C_IMAGE, nominal_A, observer_matrices, omega_jacobian
from rt_pipeline.experiment import make_camera, make_gains, make_point, run_synthetic

FAST = dict(search_points=7, refine_iterations=6)  # enough for these tests; the defaults search finer


def point_for(cfg) -> OperatingPoint:
    X0, Y0 = cfg.scene.target_start_in_camera_m
    Z0 = cfg.scene.camera_height_m
    return OperatingPoint.from_position((X0, Y0, Z0), cfg.camera_motion.linear_mps, cfg.camera_motion.angular_radps)


def noise_for(cfg, velocity_noise: float = 0.0) -> NoiseModel:
    return NoiseModel(cfg.camera.pixel_noise_px, cfg.camera.K_c, 1.0 / cfg.camera.frame_rate_hz,
                      velocity_noise, velocity_noise)


@cache
def exp1_design(alpha: float = 0.3, beta: float = 0.02, objective: str = "hinf", velocity_noise: float = 0.0):
    cfg = load_config("exp1_set1")
    options = NoiseAwareOptions(decay_rate=alpha, beta=beta, noise=noise_for(cfg, velocity_noise),
                                objective=objective, **FAST)
    design = design_noise_aware(cfg.observer.D, point_for(cfg), options)
    assert design.feasible, design.reason
    return cfg, design


def test_certified_decay_is_checked_independently_and_is_physical() -> None:
    cfg, d = exp1_design()
    alpha, beta = d.options.decay_rate, d.beta
    # recompute E, M and the real error dynamics from Eq. 3-6 here, not through the module
    D = np.array(cfg.observer.D)
    CD = C_IMAGE @ D
    E = -D @ np.linalg.pinv(CD) + d.Y @ (np.eye(2) - CD @ np.linalg.pinv(CD))
    M = np.eye(3) + E @ C_IMAGE
    J0 = f_jacobian(d.point.x, d.point.u)
    Nr = -d.K @ C_IMAGE + M @ J0
    P, tau = d.P, d.tau_decay
    PN = P @ Nr
    block = np.block([[PN + PN.T + 2 * alpha * P + tau * beta**2 * np.eye(3), P @ M], [M.T @ P, -tau * np.eye(3)]])
    assert np.linalg.eigvalsh(block)[-1] < 0
    assert np.linalg.eigvalsh(P)[0] > 0
    assert d.check.passed, d.check.failures
    assert d.certified_error_rate >= alpha * (1 - 1e-6)
    assert np.max(np.linalg.eigvals(Nr).real) <= -alpha
    # depth is observable only through parallax: the depth rate is Y32 * v_cy (D = e1, planar motion)
    v_cy = cfg.camera_motion.linear_mps[1]
    assert d.depth_rate == pytest.approx(d.y32 * v_cy, rel=1e-12)
    np.testing.assert_allclose(d.Y, thesis_structure_Y(C_IMAGE, D, d.y32), rtol=0, atol=1e-15)
    # and beta costs rate: the S-procedure needs y32 (v_cy - beta) >~ alpha, more than alpha / v_cy
    assert d.y32 * v_cy > alpha * 1.2


def test_certified_decay_holds_on_a_noise_free_closed_form_run_with_any_A() -> None:
    """V(e) = e^T P e falls at least like exp(-2 alpha t) on the exp1_set1 motion; the observer is built with
    Chapter 6's nominal A (not the J0 of the design): A cancels in the error dynamics."""
    cfg, d = exp1_design()
    A = nominal_A(cfg.camera_motion.linear_mps, cfg.camera_motion.angular_radps)
    m = observer_matrices(A, C_IMAGE, cfg.observer.D, d.K, d.Y)
    run = run_synthetic(cfg, m, ideal=True)
    assert np.all(run.status == ObserverStatus.OK)
    e = state_from_position(run.r_hat) - state_from_position(run.r_true)
    lyap = np.einsum("ki,ij,kj->k", e, d.P, e)
    envelope = lyap[0] * np.exp(-2.0 * d.options.decay_rate * run.t)
    live = lyap > 1e-10 * lyap[0]  # below that the error of interpolating y between frames is what is left
    assert np.all(lyap[live] <= envelope[live] * (1 + 1e-6))
    assert np.all(np.diff(lyap[live]) < 0)


def test_gamma_bounds_the_frequency_response_and_is_tight_without_beta() -> None:
    cfg = load_config("exp1_set1")
    pt, noise = point_for(cfg), noise_for(cfg, 0.002)
    for beta in (0.0, 0.02):
        d = design_noise_aware(cfg.observer.D, pt, NoiseAwareOptions(decay_rate=0.2, beta=beta, noise=noise, **FAST))
        assert d.feasible and d.check.passed, d.reason
        lin = linearised_error(d.K, d.Y, cfg.observer.D, pt)
        # an independent sweep: T(jw) = H [(jw - A)^-1 B S + D_ff], inputs in units of the noise sigmas
        B = np.hstack([lin.B_pixel @ noise.pixel_scale, lin.B_velocity @ noise.velocity_scale])
        Dff = np.hstack([-lin.E @ noise.pixel_scale, np.zeros((3, 6))])
        worst = max(np.linalg.norm(lin.H @ (np.linalg.solve(1j * w * np.eye(3) - lin.A, B) + Dff), 2)
                    for w in np.concatenate([[0.0], np.logspace(-3, 3, 300)]))
        assert worst <= d.gamma * (1 + 1e-6)
        if beta == 0.0:
            assert d.gamma <= 1.02 * worst  # the bounded real lemma is exact for the linear part


def test_pareto_front_gamma_falls_with_the_required_decay_rate() -> None:
    cfg = load_config("exp1_set1")
    options = NoiseAwareOptions(decay_rate=0.0, beta=0.02, noise=noise_for(cfg), **FAST)
    front = pareto_front(cfg.observer.D, point_for(cfg), options, [0.05, 0.15, 0.4])
    assert not front.infeasible_rates
    pts = front.points
    assert [p.decay_rate for p in pts] == [0.05, 0.15, 0.4]
    gammas = [p.value for p in pts]
    assert all(b >= a * (1 - 1e-6) for a, b in itertools.pairwise(gammas)), gammas
    assert gammas[-1] > 3 * gammas[0]
    assert all(p.certified_error_rate >= p.decay_rate * (1 - 1e-6) for p in pts)
    assert all(not p.dominated for p in pts)
    # the knob is Y32: faster depth convergence needs more of it, and the depth noise grows with it
    y32 = [p.y32 for p in pts]
    assert y32 == sorted(y32)
    assert pts[-1].rms_position_m[2] > 3 * pts[0].rms_position_m[2]


def test_velocity_noise_makes_gamma_flat_and_the_h2_objective_matters() -> None:
    """With camera-velocity noise the worst case of the L2 gain is the low-frequency parallax bias (dZ/Z ~ dv/v),
    which no gain reduces: gamma barely moves with Y32, so minimising it can pick a huge Y32. The RMS objective
    picks the smallest Y32 that gives the rate, with far less white-noise error."""
    _, hinf = exp1_design(alpha=0.2, velocity_noise=0.002)
    _, h2 = exp1_design(alpha=0.2, objective="h2", velocity_noise=0.002)
    assert h2.check.passed and hinf.check.passed
    assert h2.gamma <= 1.05 * hinf.gamma  # nearly as good in the worst case ...
    assert h2.rms_position_m[2] < 0.25 * hinf.rms_position_m[2]  # ... and far better on white noise
    assert h2.y32 < hinf.y32
    assert h2.rms_bound_m >= np.linalg.norm(h2.rms_position_m) * 0.95  # the bound covers the Lyapunov value
    assert verify_design(h2).passed


def _monte_carlo_linearised(lin, noise: NoiseModel, n_paths: int, n_frames: int, seed: int) -> np.ndarray:
    """Covariance of e = zeta - E n at the last frames: zeta' = A zeta + B_n n(t) + B_w w, n linearly interpolated
    between i.i.d. frame samples (the UIO's hold), w held over each frame, RK4 with 10 substeps per frame."""
    rng = np.random.default_rng(seed)
    T = noise.frame_period_s
    nsub = 10
    h = T / nsub
    Sn, Sw = noise.pixel_scale, noise.velocity_scale
    A, Bn, Bw = lin.A, lin.B_pixel, lin.B_velocity
    zeta = np.zeros((3, n_paths))
    n_prev = Sn @ rng.standard_normal((2, n_paths))
    covs = []
    for k in range(n_frames):
        n_next = Sn @ rng.standard_normal((2, n_paths))
        drive = Bw @ (Sw @ rng.standard_normal((6, n_paths)))
        for i in range(nsub):
            na = n_prev + (i / nsub) * (n_next - n_prev)
            nm = n_prev + ((i + 0.5) / nsub) * (n_next - n_prev)
            nb = n_prev + ((i + 1) / nsub) * (n_next - n_prev)
            k1 = A @ zeta + Bn @ na + drive
            k2 = A @ (zeta + 0.5 * h * k1) + Bn @ nm + drive
            k3 = A @ (zeta + 0.5 * h * k2) + Bn @ nm + drive
            k4 = A @ (zeta + h * k3) + Bn @ nb + drive
            zeta = zeta + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        n_prev = n_next
        if k >= n_frames - 45 and k % 15 == 0:
            covs.append(np.cov(zeta - lin.E @ n_prev))
    return np.mean(covs, axis=0)


def test_lyapunov_covariance_matches_a_monte_carlo_of_the_linearised_error() -> None:
    cfg, d = exp1_design(alpha=0.5, objective="h2", velocity_noise=0.002)
    noise = d.options.noise
    lin = linearised_error(d.K, d.Y, cfg.observer.D, d.point)
    mc = _monte_carlo_linearised(lin, noise, n_paths=2000, n_frames=300, seed=11)
    sampled = noise_covariance(d.K, d.Y, cfg.observer.D, d.point, noise, method="sampled")
    continuous = noise_covariance(d.K, d.Y, cfg.observer.D, d.point, noise, method="continuous")
    for pred, tol in ((sampled, 0.08), (continuous, 0.12)):
        assert np.diag(pred.x) == pytest.approx(np.diag(mc), rel=tol)
        assert pred.x_velocity[2, 2] > 0.1 * pred.x[2, 2]  # both noise sources really are in play
    # zoh hold moves the newest sample's share: the two holds differ, and each formula follows its own
    zoh = noise_covariance(d.K, d.Y, cfg.observer.D, d.point, noise, hold="zoh", method="sampled")
    assert not np.allclose(zoh.x, sampled.x, rtol=1e-3)


def test_covariance_predicts_the_uio_on_noisy_pixels() -> None:
    """The nonlinear UIO (planar motion: its error is exactly the linear system of Eq. 1) started on the truth,
    pixel noise only, 32 seeds: the spread of the depth error at the end matches the Lyapunov prediction."""
    cfg, d = exp1_design(alpha=0.5, objective="h2")
    K_c = np.array(cfg.camera.K_c)
    camera = make_camera(cfg)
    truth = syn.sample(camera, make_point(cfg, camera), np.arange(301) / 30.0)
    twist = cfg.camera_motion.twist
    m = observer_matrices(d.point.jacobian, C_IMAGE, cfg.observer.D, d.K, d.Y)
    ends = []
    for seed in range(32):
        rng = np.random.default_rng(seed)
        y = normalise(K_c, project(K_c, truth.r) + cfg.camera.pixel_noise_px * rng.standard_normal((301, 2)))
        obs = UnknownInputObserver(m)
        obs.reset(0.0, y[0], truth.x[0, 2] - d.Y[2, 1] * (y[0, 1] - truth.x[0, 1]))  # zeta(0) = 0
        for k in range(1, 301):
            assert obs.update(truth.t[k], y[k], twist) == ObserverStatus.OK
            if k >= 240 and k % 20 == 0:
                ends.append(obs.x_hat[2] - truth.x[k, 2])
    cov = noise_covariance(d.K, d.Y, cfg.observer.D, d.point, d.options.noise, method="sampled")
    predicted = math.sqrt(cov.x[2, 2])
    measured = float(np.std(ends))
    assert measured == pytest.approx(predicted, rel=0.25)


@pytest.mark.parametrize("name", ["exp1_set1", "exp2_set1"])
def test_noise_aware_gains_beat_lmi_design_at_its_own_certified_rate(name: str) -> None:
    cfg = load_config(name)
    pt, noise, beta = point_for(cfg), noise_for(cfg), float(cfg.observer.beta)
    lmi = make_gains(cfg, find_max_beta=False).matrices
    # the LMI-designed gains converge at Y32 * v_cy: that is their real depth rate (DESIGN.md section 5)
    real = linearised_error(lmi.K, lmi.Y, cfg.observer.D, pt)
    depth_rate = lmi.Y[2, 1] * cfg.camera_motion.linear_mps[1]
    assert min(-np.linalg.eigvals(real.A).real) == pytest.approx(min(depth_rate, lmi.K[0, 0]), rel=1e-6)
    alpha = 0.9 * max_certified_error_rate(lmi.K, lmi.Y, cfg.observer.D, pt, beta)
    assert alpha > 0.05
    options = NoiseAwareOptions(decay_rate=alpha, beta=beta, noise=noise, **FAST)
    theirs = evaluate_gains(lmi.K, lmi.Y, cfg.observer.D, pt, options)
    ours = design_noise_aware(cfg.observer.D, pt, options)
    assert theirs.feasible and ours.feasible, (theirs.reason, ours.reason)
    assert ours.gamma <= theirs.gamma * (1 + 1e-6)
    assert ours.rms_position_m[2] <= theirs.rms_position_m[2] * (1 + 1e-6)
    assert ours.certified_error_rate >= alpha * (1 - 1e-6)


def test_infeasibility_is_explained() -> None:
    cfg = load_config("exp1_set1")
    D = cfg.observer.D
    no_parallax = OperatingPoint((0.05, 0.1, 1.25), (0.03, 0.0, 0.0, 0.0, 0.0, -0.05))
    d = design_noise_aware(D, no_parallax, NoiseAwareOptions(decay_rate=0.1, noise=noise_for(cfg), **FAST))
    assert not d.feasible and "no parallax" in d.reason
    # beta above the parallax velocity: no Y32 gives a decay rate
    d = design_noise_aware(D, point_for(cfg), NoiseAwareOptions(decay_rate=0.1, beta=0.06, noise=noise_for(cfg),
                                                                 **FAST))
    assert not d.feasible and "beta < 0.05" in d.reason


def test_remainder_bound_is_a_real_bound_and_the_design_says_what_it_covers() -> None:
    cfg = load_config("exp1_set1")
    pt = point_for(cfg)
    J0 = pt.jacobian
    b = cfg.bounds
    region = OperatingRegion.around(pt, b.x1, b.x2, b.x3, 0.005, 0.005)
    beta = remainder_bound(J0, region)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(3000):
        x = [rng.uniform(*b.x1), rng.uniform(*b.x2), rng.uniform(*b.x3)]
        u = rng.uniform(region.u_lo, region.u_hi)
        worst = max(worst, np.linalg.norm(f_jacobian(x, u) - J0, 2))
    assert worst <= beta + 1e-12
    assert worst > 0.7 * beta
    # a planar velocity box (only v_cx, v_cy vary) has f linear in x: the remainder is the velocity change alone
    planar = OperatingRegion(b.x1, b.x2, b.x3, (0.005, 0.045, 0, 0, 0, -0.05), (0.015, 0.055, 0, 0, 0, -0.05))
    assert remainder_bound(J0, planar) == pytest.approx(math.hypot(0.005, 0.005), rel=1e-12)
    # the design reports when its beta does not cover the region
    d = design_noise_aware(cfg.observer.D, pt, NoiseAwareOptions(decay_rate=0.1, beta=0.02, region=region,
                                                                 noise=noise_for(cfg), **FAST))
    assert d.feasible and d.beta_required == pytest.approx(beta) and d.covers_region is (beta <= 0.02)
    if not d.covers_region:
        assert "holds only where" in d.reason


def test_scs_fallback_gives_the_same_design() -> None:
    cfg = load_config("exp1_set1")
    y_free = (0.0, -1.0, 8.0)
    common = dict(decay_rate=0.2, beta=0.02, noise=noise_for(cfg), y_free=y_free)
    clarabel = design_noise_aware(cfg.observer.D, point_for(cfg), NoiseAwareOptions(**common, solvers=("CLARABEL",)))
    scs = design_noise_aware(cfg.observer.D, point_for(cfg), NoiseAwareOptions(**common, solvers=("SCS",)))
    assert clarabel.solver == "CLARABEL" and scs.solver == "SCS"
    assert scs.check.passed
    assert scs.gamma == pytest.approx(clarabel.gamma, rel=0.02)


def test_a_tampered_design_fails_the_check() -> None:
    _, d = exp1_design()
    assert verify_design(d).passed
    bad = d.K.copy()
    bad[2, 1] += 3.0
    check = verify_design(d, K=bad)
    assert not check.passed and check.failures


def test_lyapunov_solvers_agree_with_scipy() -> None:
    rng = np.random.default_rng(5)
    A = rng.standard_normal((4, 4)) - 3 * np.eye(4)
    Q = rng.standard_normal((4, 4))
    Q = Q @ Q.T
    assert solve_continuous_lyapunov(A, Q) == pytest.approx(scipy.linalg.solve_continuous_lyapunov(A, -Q), abs=1e-12)
    Ad = 0.3 * rng.standard_normal((4, 4))
    assert solve_discrete_lyapunov(Ad, Q) == pytest.approx(scipy.linalg.solve_discrete_lyapunov(Ad, Q), abs=1e-12)


def test_linearised_error_is_the_jacobian_of_the_observer() -> None:
    """B_pixel of Eq. 1 against finite differences of the UIO's right-hand side in y (one Euler-free check)."""
    cfg, d = exp1_design()
    lin = linearised_error(d.K, d.Y, cfg.observer.D, d.point)
    m = observer_matrices(d.point.jacobian, C_IMAGE, cfg.observer.D, d.K, d.Y)
    G = omega_jacobian(d.point.x[:2], d.point.u)
    np.testing.assert_allclose(lin.B_pixel, m.L - m.M @ (d.point.jacobian - m.A) @ m.E + m.M @ G, atol=1e-12)
    np.testing.assert_allclose(lin.A, -d.K @ C_IMAGE + m.M @ d.point.jacobian, atol=1e-12)
