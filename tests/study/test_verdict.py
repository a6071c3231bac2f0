"""The end-of-run verdict: each rule on its own, at and beyond its limit, and the verdict of real lockstep runs."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from rt_pipeline import cli
from rt_pipeline.experiment.config import VerdictConfig, load_config
from rt_pipeline.io.recorder import FRAME_TOPIC, read_recording
from rt_pipeline.launch.lockstep import run_lockstep
from rt_pipeline.study.analysis import analyse, report_text
from rt_pipeline.study.verdict import DEGRADED, EXIT_STATUS, FAILED, OK, RunFacts, judge

LIMITS = VerdictConfig()


def facts(**changes) -> RunFacts:
    """A clean 9 s real-time run at 30 Hz, with ``changes``."""
    base = RunFacts(mode="realtime", frame_rate_hz=30.0, frames_received=271, frames_tracked=271, estimates=271,
                    velocities_received=300, stale=0, held=0, restarts=0,
                    loops={"puma": {"missed": 0, "ticks": 9000}}, frame_latency_p99_us=20_000.0,
                    tracking_rms_px=0.2)
    return dataclasses.replace(base, **changes)


def test_a_clean_run_is_ok() -> None:
    v = judge(facts(), LIMITS)
    assert (v.status, v.reasons, v.exit_status) == (OK, (), 0)


@pytest.mark.parametrize("changes, words", [
    ({"velocities_received": 0}, "no velocity received"),
    ({"frames_received": 0, "frames_tracked": 0, "estimates": 0}, "no frame received"),
    ({"frames_tracked": 0, "estimates": 0}, "no frame tracked"),
    ({"failure": "camera process died"}, "stopped early"),
])
def test_nothing_to_judge_fails(changes: dict, words: str) -> None:
    v = judge(facts(**changes), LIMITS)
    assert v.status == FAILED and v.exit_status == EXIT_STATUS[FAILED] == 1
    assert any(words in r for r in v.reasons)


@pytest.mark.parametrize("at_limit, beyond, key", [
    ({"frames_tracked": 258, "estimates": 258}, {"frames_tracked": 257, "estimates": 257}, "min_tracked_share"),
    ({"stale": 13}, {"stale": 14}, "max_stale_share"),
    ({"held": 0}, {"held": 1}, "max_held_frames"),
    ({"restarts": 0}, {"restarts": 1}, "max_restarts"),
    ({"loops": {"puma": {"missed": 90, "ticks": 9000}}}, {"loops": {"puma": {"missed": 91, "ticks": 9000}}},
     "max_missed_per_1000"),
    ({"frame_latency_p99_us": 200_000.0}, {"frame_latency_p99_us": 200_001.0}, "max_frame_latency_periods"),
    ({"tracking_rms_px": 2.0}, {"tracking_rms_px": 2.01}, "max_tracking_rms_px"),
])
def test_each_limit_degrades_just_beyond_it(at_limit: dict, beyond: dict, key: str) -> None:
    assert judge(facts(**at_limit), LIMITS).status == OK
    v = judge(facts(**beyond), LIMITS)
    assert v.status == DEGRADED and v.exit_status == 3
    assert len(v.reasons) == 1 and f"verdict.{key}" in v.reasons[0]


def test_the_cameras_dropped_frames_are_judged_against_its_frames_due_not_its_loop_ticks() -> None:
    camera = {"missed": 3, "ticks": 105, "periods": 300, "unit": "frames"}  # 3 of 300 frames: within 10 per 1000
    assert judge(facts(loops={"camera": camera}), LIMITS).status == OK
    v = judge(facts(loops={"camera": camera | {"missed": 4}}), LIMITS)
    assert v.status == DEGRADED and "camera loop missed 4 of 300 frames (13.3 per 1000" in v.reasons[0]


def test_limits_are_the_configs() -> None:
    loose = dataclasses.replace(LIMITS, max_held_frames=100, max_restarts=5)
    assert judge(facts(held=50, restarts=2), loose).status == OK


def test_a_cut_recording_and_a_weakly_observable_motion_degrade() -> None:
    assert judge(facts(truncated="cut in the data section"), LIMITS).status == DEGRADED
    v = judge(facts(too_slow="below 5 cm not within 9 s"), LIMITS)
    assert v.status == DEGRADED and "weakly observable" in v.reasons[0]


def _short(path: str | Path, duration: float, **sections):
    cfg = load_config(path)
    changes = {"experiment": dataclasses.replace(cfg.experiment, duration_s=duration)}
    for name, values in sections.items():
        changes[name] = dataclasses.replace(getattr(cfg, name), **values)
    return dataclasses.replace(cfg, **changes)


def test_a_velocity_outage_and_a_lost_marker_are_counted_and_degrade(tmp_path: Path) -> None:
    cfg = _short("exp2_set1", 6.0, faults={"schedule": "velocity_dropout 2 3.5; marker_out_of_view 4.5 5"})
    path = tmp_path / "run.mcap"
    run_lockstep(cfg, seed=0, recording=path)
    a = analyse(read_recording(path, skip=(FRAME_TOPIC,)))
    d = a.degraded_frames
    assert 40 <= d["held"] <= 47 and d["stale"] >= d["held"] and d["restarted"] >= 1  # 1.5 s at 30 Hz, less wait
    assert 14 <= d["untracked"] <= 17 and d["no_estimate"] == d["untracked"]
    assert a.verdict.status == DEGRADED
    text = report_text(a)
    assert "held" in text and "restarted" in text and "untracked" in text and "nan" not in text
    # the times to 5 cm / 2 cm skip the frames without an estimate, and say how many
    assert a.time_to(0.05) is not None and a.summary()["convergence_frames_skipped"] == d["no_estimate"]


def test_rtp_report_exit_status_follows_the_verdict(tmp_path: Path, capsys) -> None:
    cfg = _short("exp2_set1", 4.0, faults={"schedule": "velocity_dropout 2 3"})
    path = tmp_path / "run.mcap"
    run_lockstep(cfg, seed=0, recording=path)
    out = tmp_path / "report.json"
    assert cli.main(["report", str(path), "--json", str(out)]) == 3
    report = json.loads(out.read_text())
    assert report["verdict"] == DEGRADED and report["reasons"] and report["degraded_frames"]["held"] > 0
    assert cli.main(["report", str(path), "--accept-degraded"]) == 0
    assert "verdict: degraded" in capsys.readouterr().out
