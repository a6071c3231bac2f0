"""The annealed UIO: the dwell-time certificate, the schedule of model (S1), the switch that keeps the estimate,
and the composite Lyapunov function on a noise-free closed-form run."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from rt_pipeline.config import load_config
from rt_pipeline.core import synthetic as syn
from rt_pipeline.core.perspective import state_from_position
from rt_pipeline.core.switching import (
    SwitchedGains,
    SwitchedObserver,
    dwell_time_s,
    rung_schedule,
)
from rt_pipeline.core.uio import ObserverStatus, UnknownInputObserver
from rt_pipeline.estimators import _annealed_gains
from rt_pipeline.experiment import make_camera, make_point


def test_the_dwell_time_makes_the_composite_function_non_increasing_at_the_switch() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        a = rng.standard_normal((3, 3))
        P1 = a @ a.T + 0.5 * np.eye(3)
        b = rng.standard_normal((3, 3))
        P2 = b @ b.T + 0.5 * np.eye(3)
        mu, tau = dwell_time_s(P1, P2, 0.7)
        e = rng.standard_normal((2000, 3))
        ratio = np.einsum("ki,ij,kj->k", e, P2, e) / np.einsum("ki,ij,kj->k", e, P1, e)
        assert ratio.max() <= mu * (1 + 1e-9) and ratio.max() > 0.9 * mu  # mu is the tight jump bound
        assert tau == pytest.approx(max(0.0, math.log(mu)) / 1.4)
    assert dwell_time_s(np.eye(3), 2.0 * np.eye(3), 0.5) == pytest.approx((2.0, math.log(2.0)))
    assert dwell_time_s(np.eye(3), 0.5 * np.eye(3), 0.5) == pytest.approx((0.5, 0.0))  # V falls: no dwell
    with pytest.raises(ValueError, match="rate"):
        dwell_time_s(np.eye(3), np.eye(3), 0.0)


def test_the_rung_schedule_switches_where_the_next_rung_makes_the_error_fall_faster() -> None:
    r, f, e0 = (2.4, 1.5, 0.9), (0.010, 0.006, 0.004), 0.6
    times = rung_schedule(r, f, e0, duration_s=60.0, dt_s=1e-4)
    assert len(times) == 2 and times[0] < times[1]
    # on rung 0, e^2(t) = f0^2 + (e0^2 - f0^2) exp(-2 r0 t) (S1); the switch is where rung 1's fall is faster
    target = (r[0] * f[0] ** 2 - r[1] * f[1] ** 2) / (r[0] - r[1])
    t1 = -math.log((target - f[0] ** 2) / (e0**2 - f[0] ** 2)) / (2 * r[0])
    assert times[0] == pytest.approx(t1, abs=2e-4)
    # just before the switch rung 0 lowers e^2 faster; just after, rung 1 does
    for t, faster in ((t1 * 0.99, 0), (t1 * 1.01, 1)):
        e2 = f[0] ** 2 + (e0**2 - f[0] ** 2) * math.exp(-2 * r[0] * t)
        rates = [-2 * r[i] * (e2 - f[i] ** 2) for i in (0, 1)]
        assert int(np.argmin(rates)) == faster
    with pytest.raises(ValueError, match="fall"):
        rung_schedule((1.0, 2.0), f[:2], e0, 9.0)


def _two_rung_gains(planned: float) -> SwitchedGains:
    cfg = load_config("exp1_set1")
    full = _annealed_gains(cfg)
    return SwitchedGains.certify(full.matrices[:2], full.P[:2], full.rates[:2], full.certified_rates[:2], (planned,))


def test_a_switch_waits_for_its_dwell_time_and_keeps_the_estimate() -> None:
    gains = _two_rung_gains(planned=0.0)
    assert gains.switch_times_s[0] == pytest.approx(gains.dwell_s[0])  # delayed to the dwell
    late = _two_rung_gains(planned=gains.dwell_s[0] + 1.0)
    assert late.switch_times_s[0] == pytest.approx(gains.dwell_s[0] + 1.0)  # the plan, when it is later
    obs = SwitchedObserver(late)
    ref = UnknownInputObserver(late.matrices[0])
    u = (0.0, 0.05, 0.0, 0.0, 0.0, -0.07)
    y = (0.01, 0.02)
    obs.reset(0.0, y, 1.0 / 1.4)
    ref.reset(0.0, y, 1.0 / 1.4)
    t_switch = late.switch_times_s[0]
    k = 1
    while k / 30.0 < t_switch:  # before the switch: the first rung's UIO, to the bit
        y = (0.01 + 0.001 * k, 0.02 - 0.0005 * k)
        assert obs.update(k / 30.0, y, u) == ref.update(k / 30.0, y, u) == ObserverStatus.OK
        assert obs.x_hat == ref.x_hat and obs.rung == 0
        k += 1
    # at the switch: the second rung's UIO started from the estimate so far (z = x_hat + E y)
    m = late.matrices[1]
    after = UnknownInputObserver(m)
    after.reset(ref.t, ref.y, ref.x_hat[2])
    after.z = tuple(np.array(ref.x_hat) + m.E @ np.array(ref.y))
    after.x_hat = ref.x_hat
    y = (0.01 + 0.001 * k, 0.02 - 0.0005 * k)
    obs.update(k / 30.0, y, u)
    after.update(k / 30.0, y, u)
    assert obs.rung == 1
    np.testing.assert_allclose(obs.x_hat, after.x_hat, rtol=0, atol=1e-15)


def test_the_composite_lyapunov_function_falls_on_a_noise_free_run() -> None:
    """Exp1_set1's motion in closed form, y exact: V of the rung in use falls within its certified envelope on
    every rung and does not jump up at a switch (the dwell times), and the error converges."""
    cfg = load_config("exp1_set1")
    gains = _annealed_gains(cfg)
    assert len(gains.rates) >= 4 and all(b < a for a, b in itertools.pairwise(gains.rates))
    camera = make_camera(cfg)
    times = np.arange(0, 271) / 30.0
    truth = syn.sample(camera, make_point(cfg, camera), times)
    obs = SwitchedObserver(gains)
    obs.reset(0.0, truth.x[0, :2], 1.0 / cfg.observer.initial_depth_m)
    twist = cfg.camera_motion.twist
    V, rung = [], []
    for k, t in enumerate(times):
        if k:
            assert obs.update(float(t), tuple(truth.x[k, :2]), twist) == ObserverStatus.OK
        e = np.array(obs.x_hat) - truth.x[k]
        V.append(float(e @ gains.P[obs.rung] @ e))
        rung.append(obs.rung)
    V, rung = np.array(V), np.array(rung)
    assert rung[-1] == len(gains.rates) - 1 and np.all(np.diff(rung) >= 0)
    switch = np.flatnonzero(np.diff(rung)) + 1
    for k in switch:  # V_(i+1) at the switch is below V_i where rung i began
        start = np.flatnonzero(rung == rung[k - 1])[0]
        assert V[k] <= V[start] * (1 + 1e-6), (k, V[k], V[start])
    for i in range(len(gains.rates)):  # within each rung, at least the certified decay (while above numerics)
        idx = np.flatnonzero(rung == i)
        v = V[idx]
        envelope = v[0] * np.exp(-2.0 * gains.certified_rates[i] * (times[idx] - times[idx[0]]))
        live = v > 1e-10 * V[0]
        assert np.all(v[live] <= envelope[live] * (1 + 1e-6)), i
    r_err = np.linalg.norm(np.array(obs.position) - truth.r[-1])
    assert r_err < 1e-3 and gains.certificate().startswith(f"{len(switch)} switches")
    assert np.all(np.isfinite(state_from_position(truth.r)))
