"""Gain scheduling over a velocity box (Chapter 6's time-varying A): one P at every vertex, interpolated gains
inside, V(e) falling on a closed-form run with time-varying velocities, and infeasible boxes named."""

from __future__ import annotations

import math
import tracemalloc
from functools import cache

import numpy as np
import pytest

from rt_pipeline.core.design.lmi import lmi_block
from rt_pipeline.core.design.polytopic import PolytopeOptions, VelocityBox, a_matrix, design_polytopic
from rt_pipeline.core.design.uio_matrices import C_IMAGE, check_identities, observer_matrices
from rt_pipeline.core.model import synthetic as syn
from rt_pipeline.core.observers.interface import ObserverStatus
from rt_pipeline.core.observers.scheduled import GainStatus, ScheduledGains
from rt_pipeline.core.observers.uio import UnknownInputObserver
from rt_pipeline.errors import PolytopeInfeasibleError
from rt_pipeline.experiment.config import list_experiments, load_config

E1 = np.array([[1.0], [0.0], [0.0]])
STATE_BOX = ((-0.5418, 0.5991), (-0.4616, 0.1788), (0.5, 1.0 / 0.3))
# planar camera motion (v_cz = omega_x = omega_y = 0): the velocities a downward camera over the table has
BOX = VelocityBox(lo=(0.0, 0.02, 0.0, 0.0, 0.0, -0.08), hi=(0.02, 0.04, 0.0, 0.0, 0.0, -0.02))


@cache
def design(model: str = "jacobian", common_gain: bool = False):
    return design_polytopic(BOX, E1, PolytopeOptions(beta=0.005, decay_rate=0.05, a_model=model,
                                                     common_gain=common_gain), state_box=STATE_BOX)


def twist(t: float) -> tuple[float, ...]:
    """Inside BOX, varying on three incommensurate periods."""
    return (0.01 + 0.009 * math.sin(0.7 * t), 0.03 + 0.009 * math.sin(1.3 * t + 1.0), 0.0, 0.0, 0.0,
            -0.05 + 0.025 * math.sin(0.4 * t))


@pytest.mark.parametrize("model", ["jacobian", "chapter6"])
def test_one_P_satisfies_eq_3_23_at_every_vertex(model: str) -> None:
    d = design(model)
    assert d.n_vertices == (4 if model == "jacobian" else 8)  # chapter6 also schedules omega_z
    assert np.linalg.eigvalsh(d.P)[0] > 0
    for u, A, K in zip(d.vertices_u, d.A_vertices, d.K_vertices, strict=True):
        np.testing.assert_allclose(A, a_matrix(u, model), rtol=0, atol=1e-15)
        m = observer_matrices(A, C_IMAGE, E1, K, d.Y)  # rebuilt here, not taken from the design
        assert np.linalg.eigvalsh(lmi_block(m, d.P, 0.005, decay_rate=0.05))[-1] < 0
        assert np.max(np.linalg.eigvals(m.N).real) < 0
        assert check_identities(m).ok(1e-10)
    assert d.certified_decay_rate >= 2 * 0.05
    assert all(c.passed for c in d.checks)


def test_interpolated_gains_keep_the_identities_and_the_lmi_inside_the_box() -> None:
    d = design()
    gains = ScheduledGains(d)
    rng = np.random.default_rng(2)
    for _ in range(200):
        u = rng.uniform(BOX.lo, BOX.hi)
        assert gains.update(u[:3], u[3:]) == GainStatus.IN_BOX
        assert gains.weights.sum() == pytest.approx(1.0) and np.all(gains.weights >= 0)
        np.testing.assert_allclose(gains.A, a_matrix(u, "jacobian"), rtol=0, atol=1e-15)
        m = observer_matrices(gains.A, C_IMAGE, E1, gains.K, d.Y)
        np.testing.assert_allclose(gains.N, m.N, rtol=0, atol=1e-12)
        np.testing.assert_allclose(gains.L, m.L, rtol=0, atol=1e-12)
        assert np.max(np.abs(gains.N @ gains.M + gains.L @ C_IMAGE - gains.M @ gains.A)) < 1e-12  # Eq. 3-8
        assert np.linalg.eigvalsh(lmi_block(m, d.P, 0.005, decay_rate=0.05))[-1] < 0
        N, L, A = gains.tuples_at(tuple(u))
        assert np.array(N) == pytest.approx(gains.N) and np.array(L) == pytest.approx(gains.L)
        assert np.array(A) == pytest.approx(gains.A)
    # at a vertex the weights are one-hot and the vertex gains come back exactly
    for i, u in enumerate(d.vertices_u):
        gains.update(u[:3], u[3:])
        np.testing.assert_allclose(gains.K, d.K_vertices[i], rtol=0, atol=1e-15)


def test_outside_the_box_the_gains_are_clamped_and_say_so() -> None:
    gains = ScheduledGains(design())
    assert gains.update((0.05, 0.03, 0.0), (0.0, 0.0, -0.05)) == GainStatus.OUTSIDE_BOX
    K_out = gains.K.copy()
    assert gains.update((0.02, 0.03, 0.0), (0.0, 0.0, -0.05)) == GainStatus.IN_BOX
    np.testing.assert_allclose(gains.K, K_out, rtol=0, atol=1e-15)
    assert gains.update((0.01, 0.03, 0.001), (0.0, 0.0, -0.05)) == GainStatus.OUTSIDE_BOX  # v_cz: not scheduled
    assert "however fast it varies" in gains.guarantee and "nothing is guaranteed" in gains.guarantee


def test_update_allocates_nothing_large() -> None:
    gains = ScheduledGains(design())
    K = gains.K
    gains.update((0.01, 0.03, 0.0), (0.0, 0.0, -0.05))
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for k in range(2000):
        gains.update((0.01 + 1e-6 * k, 0.03, 0.0), (0.0, 0.0, -0.05))
    peak = tracemalloc.get_traced_memory()[1]
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    growth = sum(s.size_diff for s in after.compare_to(before, "filename"))
    assert peak < 8_000, peak
    assert growth < 2_000, growth
    assert gains.K is K  # the same arrays, written in place


def test_v_decreases_on_a_closed_form_run_with_time_varying_velocities() -> None:
    """The camera's twist varies inside the box on three periods; the scheduled UIO (gains re-evaluated at every
    RK4 stage) has V(e) = e^T P e falling every frame and below V(0) exp(-xi t), xi the certified rate."""
    d = design()
    duration = 9.0
    camera = syn.SampledCamera(twist, duration + 0.1, dt=1e-3)
    R0, c0 = camera.pose(0.0)
    truth = syn.sample(camera, syn.StaticPoint(tuple(c0 + R0 @ np.array([0.05, 0.02, 0.8]))),
                       np.arange(int(duration * 30) + 1) / 30.0)
    assert all(BOX.contains(u) for u in truth.u)
    obs = UnknownInputObserver(ScheduledGains(d))
    obs.reset(0.0, truth.x[0, :2], 1.0 / 1.4)  # the thesis's 0.6 m initial depth error
    lyap = [float((np.array(obs.x_hat) - truth.x[0]) @ d.P @ (np.array(obs.x_hat) - truth.x[0]))]
    for k in range(1, truth.t.size):
        assert obs.update(truth.t[k], truth.x[k, :2], twist) == ObserverStatus.OK
        e = np.array(obs.x_hat) - truth.x[k]
        lyap.append(float(e @ d.P @ e))
    lyap = np.array(lyap)
    live = lyap > 1e-8 * lyap[0]  # below that: the error of interpolating y between frames
    assert live[: int(4 * 30)].all()
    assert np.all(np.diff(lyap[live]) < 0)
    assert np.all(lyap <= lyap[0] * np.exp(-d.certified_decay_rate * truth.t) * (1 + 1e-6))


def test_degenerate_box_is_the_plain_uio() -> None:
    v, w = (0.01, 0.05, 0.0), (0.0, 0.0, -0.05)
    d = design_polytopic(VelocityBox((*v, *w), (*v, *w)), E1, PolytopeOptions(beta=0.01))
    assert d.n_vertices == 1
    gains = ScheduledGains(d)
    sched = UnknownInputObserver(gains)
    plain = UnknownInputObserver(d.matrices_at_vertex(0))
    for obs in (sched, plain):
        obs.reset(0.0, (0.05, 0.1), 0.7)
        for k in range(1, 31):
            obs.update(k / 30.0, (0.05 - 0.01 * k / 30.0, 0.1 - 0.05 * k / 30.0), (*v, *w))
    assert sched.x_hat == pytest.approx(plain.x_hat, abs=1e-14)


def test_common_gain_option_gives_one_K() -> None:
    d = design(common_gain=True)
    assert np.ptp(d.K_vertices, axis=0) == pytest.approx(np.zeros((3, 2)), abs=1e-14)


def test_chapter6_model_is_certified_only_for_the_beta_it_was_given() -> None:
    """Chapter 6's A keeps omega_z, which belongs to g(y, u): f - A x then has |omega_z| in its Lipschitz constant,
    far above the beta the LMI accepts; the jacobian model's remainder on a planar box is zero."""
    honest, chapter6 = design("jacobian"), design("chapter6")
    assert honest.beta_required == pytest.approx(0.0, abs=1e-15)
    assert chapter6.beta_required >= max(abs(BOX.lo[5]), abs(BOX.hi[5]))
    assert chapter6.beta_required > chapter6.options.beta
    assert "covers the real plant only where" in chapter6.guarantee
    assert "covers the real plant there" in honest.guarantee


def test_zero_parallax_in_the_configured_bounds_is_named() -> None:
    cfg = load_config("exp1_set1")
    box = VelocityBox.from_bounds(cfg.bounds.camera_linear_max_mps, cfg.bounds.camera_angular_max_radps)
    with pytest.raises(PolytopeInfeasibleError) as err:
        design_polytopic(box, cfg.observer.D, PolytopeOptions(beta=0.01, a_model="chapter6"))
    assert err.value.bound == "bounds.camera_linear_max_mps[1] (v_cy)"
    assert "reaches zero" in str(err.value) and "[-0.05, 0.05]" in str(err.value)


def test_a_too_wide_interval_and_a_too_large_beta_are_named() -> None:
    # the parallax velocity v_cy in [0.006, 0.018]: beta = 0.005 is above what its low end allows
    box = VelocityBox((0.017, 0.006, 0.0, 0.0, 0.0, -0.05), (0.033, 0.018, 0.0, 0.0, 0.0, -0.05))
    with pytest.raises(PolytopeInfeasibleError) as err:
        design_polytopic(box, E1, PolytopeOptions(beta=0.005, uub=True))
    assert err.value.bound == "v_cy"
    assert "too wide" in str(err.value)
    # and beta far above |v_cy| / sqrt(2) fails even at the centre: the bound at fault is beta, not the box
    with pytest.raises(PolytopeInfeasibleError) as err:
        design_polytopic(box, E1, PolytopeOptions(beta=0.05))
    assert err.value.bound == "beta"


def _motion_box(cfg) -> VelocityBox:
    cm = cfg.camera_motion
    return VelocityBox.around(cm.linear_mps, cm.angular_radps, cm.linear_amplitude_mps, cm.angular_amplitude_radps)


EXPECTED = {"exp1_set4": "camera_motion.linear_mps[0] +- amplitude (v_cx)",
            "exp2_set3": "camera_motion.linear_mps[1] +- amplitude (v_cy)"}


@pytest.mark.parametrize("name", list_experiments())
def test_each_config_s_motion_box(name: str) -> None:
    """Every set's own velocity range (nominal +- amplitude) with its beta: feasible except where the parallax
    velocity's low end is too small for the configured beta; the Assumption 2.1 box never is."""
    cfg = load_config(name)
    b = cfg.bounds
    x0 = (*(np.array(cfg.scene.target_start_in_camera_m) / cfg.scene.camera_height_m), 1 / cfg.scene.camera_height_m)
    options = PolytopeOptions(beta=float(cfg.observer.beta), uub=cfg.observer.uub, x_nominal=tuple(x0))
    if name in EXPECTED:
        with pytest.raises(PolytopeInfeasibleError) as err:
            design_polytopic(_motion_box(cfg), cfg.observer.D, options)
        assert err.value.bound == EXPECTED[name]
    else:
        d = design_polytopic(_motion_box(cfg), cfg.observer.D, options, state_box=(b.x1, b.x2, b.x3))
        assert all(c.passed for c in d.checks)
    with pytest.raises(PolytopeInfeasibleError) as err:
        design_polytopic(VelocityBox.from_bounds(b.camera_linear_max_mps, b.camera_angular_max_radps),
                         cfg.observer.D, options)
    assert "bounds.camera_linear_max_mps" in err.value.bound
