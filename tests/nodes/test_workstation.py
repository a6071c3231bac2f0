"""The workstation's per-frame rules (``FrameEstimation``), shared with the offline runs on recordings: start at
the configured depth, hold on a stale velocity source and restart when it is back, restart after a long gap,
update otherwise; every case counted and flagged."""

from __future__ import annotations

import dataclasses

import pytest

from rt_pipeline.core.observers.interface import ObserverStatus
from rt_pipeline.experiment.config import load_config
from rt_pipeline.experiment.estimators import make_estimator
from rt_pipeline.nodes.workstation import FrameEstimation, WorkstationCounters
from rt_pipeline.wire.messages import CameraVelocity, Estimate

FRAME_NS = 33_333_333
TWIST = ((0.0, 0.05, 0.0), (0.0, 0.0, -0.07))


def estimation(on_stale: str = "hold") -> FrameEstimation:
    cfg = load_config("exp1_set1")
    observer = dataclasses.replace(cfg.observer, on_stale_velocity=on_stale)
    return FrameEstimation(make_estimator(cfg, "lmi"), observer, WorkstationCounters())


def feed(est: FrameEstimation, until_ns: int, start_ns: int = 0) -> None:
    """Velocity samples every frame period from ``start_ns`` up to ``until_ns``."""
    t = start_ns
    while t <= until_ns:
        if est.velocity.newest_ns is None or t > est.velocity.newest_ns:
            est.add_velocity(CameraVelocity(t // FRAME_NS, t, *TWIST))
        t += FRAME_NS


def y_at(k: int) -> tuple[float, float]:
    return (0.01 + 1e-4 * k, 0.02 - 2e-4 * k)


def test_the_first_tracked_frame_starts_at_the_configured_depth() -> None:
    est = estimation()
    feed(est, 2 * FRAME_NS)
    assert est.estimate(FRAME_NS, None) == (int(ObserverStatus.NOT_INITIALISED), Estimate.FLAG_NO_MEASUREMENT)
    status, flags = est.estimate(2 * FRAME_NS, y_at(2))
    assert (status, flags) == (int(ObserverStatus.OK), 0)
    assert est.t_first_ns == 2 * FRAME_NS
    assert est.estimator.x_hat == pytest.approx((*y_at(2), 1.0 / est.options.initial_depth_m))
    assert est.estimate(3 * FRAME_NS, None) == (0, Estimate.FLAG_NO_MEASUREMENT)  # lost after the start
    assert est.counters.velocities == 3


def test_frames_update_the_estimator_with_the_interpolated_velocity() -> None:
    est = estimation()
    feed(est, 10 * FRAME_NS)
    est.estimate(0, y_at(0))
    updates = est.estimator.updates
    for k in range(1, 10):
        status, flags = est.estimate(k * FRAME_NS, y_at(k))
        assert status >= 0 and flags == 0
    assert est.estimator.updates == updates + 9 and est.counters.restarts == 0
    assert len(est.counters.observer_us) == 10


def test_a_stale_velocity_source_holds_the_estimate_then_restarts_from_it() -> None:
    est = estimation("hold")
    feed(est, 3 * FRAME_NS)
    held = None
    for k in range(12):  # no velocity sample after frame 3: stale once velocity_stale_s has passed
        before = est.estimator.x_hat
        status, flags = est.estimate(k * FRAME_NS, y_at(k))
        if flags & Estimate.FLAG_VELOCITY_STALE:
            held = before if held is None else held
            assert status == int(ObserverStatus.OK) and est.estimator.x_hat == held  # frozen
            assert flags & Estimate.FLAG_HELD
    assert held is not None
    c = est.counters
    assert c.stale_frames >= 3 and c.held_frames == c.stale_frames and c.stale_episodes == 1
    feed(est, 13 * FRAME_NS, start_ns=12 * FRAME_NS)
    status, flags = est.estimate(12 * FRAME_NS, y_at(12))
    assert flags == Estimate.FLAG_RESTARTED and c.restarts == 1 and c.recoveries == 1  # back, from the held depth
    assert est.estimator.x_hat[2] == pytest.approx(held[2])


def test_predict_keeps_integrating_through_a_stale_source() -> None:
    est = estimation("predict")
    feed(est, 3 * FRAME_NS)
    for k in range(12):
        status, _ = est.estimate(k * FRAME_NS, y_at(k))
        assert status >= 0
    assert est.counters.stale_frames >= 3 and est.counters.held_frames == 0 and est.counters.restarts == 0


def test_a_gap_longer_than_the_limit_restarts_from_the_held_depth() -> None:
    est = estimation()
    feed(est, 40 * FRAME_NS)
    for k in range(5):
        est.estimate(k * FRAME_NS, y_at(k))
    depth = est.estimator.x_hat[2]
    gap = est.options.max_measurement_gap_s
    k = 5 + int(gap * 30) + 2  # lost for longer than max_measurement_gap_s
    status, _ = est.estimate(k * FRAME_NS, y_at(k))
    assert status == int(ObserverStatus.OK) and est.counters.restarts == 1
    assert est.estimator.x_hat == pytest.approx((*y_at(k), depth))


def test_a_refused_update_is_counted() -> None:
    est = estimation()
    feed(est, 3 * FRAME_NS)
    est.estimate(FRAME_NS, y_at(1))
    status, _ = est.estimate(FRAME_NS, y_at(1))  # the same time again
    assert status == int(ObserverStatus.TIME_NOT_INCREASING) and est.counters.observer_errors == 1
