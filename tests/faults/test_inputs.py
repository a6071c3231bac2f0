"""Faults at the workstation's inputs, in lockstep (deterministic): the velocity source going stale and coming
back, and camera faults (frames dropped, black, of another size, the marker out of view). Each is counted
exactly, the estimates are flagged, the tracker re-acquires and the estimate still converges."""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest

from rt_pipeline.experiment.config import load_config
from rt_pipeline.launch.lockstep import EPOCH_NS, run_lockstep
from rt_pipeline.wire.fault_schedule import Fault
from rt_pipeline.wire.messages import Estimate, decode

FRAME_S = 1.0 / 30.0


@cache
def _cfg(on_stale: str = "hold"):
    cfg = load_config("exp1_set1")
    return dataclasses.replace(cfg, observer=dataclasses.replace(cfg.observer, on_stale_velocity=on_stale))


def _run(faults: tuple, on_stale: str = "hold"):
    cfg = _cfg(on_stale)
    log: list = []
    result = run_lockstep(cfg, seed=3, log=log, faults=faults)
    estimates = [decode(payload) for key, payload in log if key == "rtp/observer/estimate"]
    truth = result.truth.relative(np.array([e.sample_time_ns for e in estimates]))
    for e, p in zip(estimates, truth, strict=True):
        _TRUTH[id(e)] = p
    return result, estimates


_TRUTH: dict[int, np.ndarray] = {}


def _t(e: Estimate) -> float:
    return (e.sample_time_ns - EPOCH_NS) / 1e9


def _error(_result, e: Estimate) -> float:
    return float(np.linalg.norm(np.subtract(e.position, _TRUTH[id(e)])))


def test_stale_velocities_are_flagged_the_estimate_is_held_and_integration_resumes():
    result, est = _run((Fault("velocity_dropout", 3.0, 3.6),))
    ws = result.workstation.counters
    assert result.counters["injected"]["velocity_dropout"] == 18  # 0.6 s at 30 Hz
    flagged = [e for e in est if e.flags & Estimate.FLAG_VELOCITY_STALE]
    # stale from 150 ms after the last sample before 3.0 s until the first sample after 3.6 s
    assert flagged and 3.1 < _t(flagged[0]) < 3.2 and 3.55 < _t(flagged[-1]) < 3.65
    assert all(3.1 < _t(e) < 3.65 for e in flagged)
    assert ws.stale_episodes == 1 and ws.recoveries == 1 and ws.restarts == 1
    assert ws.held_frames == ws.stale_frames == len(flagged)
    held = {tuple(e.x_hat) for e in flagged}
    assert len(held) == 1  # frozen while stale
    after = [e for e in est if _t(e) > 3.7]
    assert after and not any(e.flags & Estimate.FLAG_VELOCITY_STALE for e in after)
    assert _error(result, est[-1]) < 0.5 * _error(result, est[0])


def test_with_predict_the_observer_integrates_on_with_the_last_velocity_and_flags_it():
    result, est = _run((Fault("velocity_dropout", 3.0, 3.6),), on_stale="predict")
    flagged = [e for e in est if e.flags & Estimate.FLAG_VELOCITY_STALE]
    assert flagged and result.workstation.counters.held_frames == 0
    assert len({tuple(e.x_hat) for e in flagged}) == len(flagged)  # the estimate moves
    assert _error(result, est[-1]) < 0.5 * _error(result, est[0])


@pytest.mark.parametrize(("kind", "counted_as"), [("frame_drop", None), ("black_frame", "lost"),
                                                  ("resolution", "lost"), ("marker_out_of_view", "lost")])
def test_camera_faults_are_counted_flagged_and_the_tracker_reacquires(kind, counted_as):
    window = (4.0, 4.5)
    result, est = _run((Fault(kind, *window),))
    ws = result.workstation.counters
    inside = [e for e in est if window[0] <= _t(e) < window[1]]
    n_window = 15  # frames exposed in [4.0, 4.5)
    if kind == "frame_drop":
        assert result.counters["injected"]["frame_drop"] == n_window and not inside
        assert ws.frames == len(est) == 271 - n_window
    else:
        if kind != "marker_out_of_view":
            assert result.counters["injected"][kind] == n_window
        assert len(inside) == n_window
        assert all(e.flags & Estimate.FLAG_NO_MEASUREMENT for e in inside)
        assert ws.lost == n_window
    # re-acquired at the first frame after the window, and the observer restarted from its held depth
    after = [e for e in est if _t(e) >= window[1]]
    assert not after[0].flags & Estimate.FLAG_NO_MEASUREMENT
    assert ws.restarts == 1  # 0.5 s without a measurement is more than observer.max_measurement_gap_s
    assert _error(result, est[-1]) < 0.5 * _error(result, est[0])


def test_a_short_gap_is_bridged_without_a_restart():
    result, _ = _run((Fault("black_frame", 4.0, 4.1),))  # 3 frames, 133 ms between measurements
    assert result.workstation.counters.lost == 3 and result.workstation.counters.restarts == 0


def test_unknown_fault_kinds_and_empty_windows_are_refused():
    with pytest.raises(ValueError, match="unknown fault kind"):
        Fault("gremlins", 0.0, 1.0)
    with pytest.raises(ValueError, match="not after start"):
        Fault("frame_drop", 2.0, 2.0)


@pytest.mark.parametrize("schedule", ["gremlins 1 2", "black_frame 2", "frame_drop a b", "resolution 3 1"])
def test_a_bad_fault_schedule_is_one_line_naming_the_key(tmp_path, schedule):
    from rt_pipeline.errors import ConfigError

    path = tmp_path / "bad.toml"
    path.write_text(f'base = "{(load_config("exp1_set1").source)}"\n[faults]\nschedule = "{schedule}"\n')
    with pytest.raises(ConfigError) as err:
        load_config(str(path))
    assert "faults.schedule" in str(err.value) and "\n" not in str(err.value)
