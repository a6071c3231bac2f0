"""rtp reproduce runs each set and seed once and every other estimator on that run's measurements: each
estimator's analysis must be the one a run of its own gives."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from rt_pipeline.experiment.config import load_config
from rt_pipeline.launch.lockstep import run_lockstep
from rt_pipeline.study.analysis import analyse
from rt_pipeline.study.kc import resolve_kc
from rt_pipeline.study.replay import run_on_recording, with_estimator
from rt_pipeline.study.reproduce import run_one


def _short(name: str, duration_s: float):
    cfg = load_config(name)
    return dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=duration_s))


def _run(cfg, estimator: str, seed: int):
    cfg, kc = resolve_kc(dataclasses.replace(cfg, observer=dataclasses.replace(cfg.observer, estimator=estimator)))
    return cfg, run_lockstep(cfg, seed=seed, notices=False, kc=kc.to_dict(), in_memory=True).recording


def _plain(summary: dict) -> dict:
    return json.loads(json.dumps(summary, default=str))


@pytest.mark.parametrize(("name", "seed", "estimators"), [("exp2_set1", 3, ("lmi", "ekf", "thesis")),
                                                          ("exp1_set3", 1, ("scheduled",))])
def test_an_estimator_on_another_runs_measurements_is_analysed_as_its_own_run(name: str, seed: int,
                                                                             estimators: tuple[str, ...]) -> None:
    """A moving target and a static one, the faults of neither: every field of the summary (RMS, times to
    5 cm and 2 cm, flags, verdict, prediction) is the same, bit for bit."""
    _, carrier = _run(_short(name, 4.0), "riccati", seed)
    for estimator in estimators:
        cfg, rec = _run(_short(name, 4.0), estimator, seed)
        own = _plain(analyse(rec).summary())
        replayed = _plain(analyse(with_estimator(carrier, cfg, estimator)).summary())
        assert replayed["estimator"] == estimator
        assert {k: v for k, v in replayed.items() if v != own.get(k)} == {}, estimator
    assert _plain(analyse(carrier).summary())["rms_m"] != own["rms_m"]  # the estimators do differ


def test_held_frames_and_lost_tracks_replay_as_the_workstation_had_them() -> None:
    """With velocity drop-outs (held estimates, restarts) and the marker out of view (no measurement)."""
    base = _short("exp2_set1", 5.0)
    base = dataclasses.replace(base, faults=dataclasses.replace(
        base.faults, schedule="velocity_dropout 2 2.5; marker_out_of_view 3 3.3"))
    _, carrier = _run(base, "riccati", 4)
    cfg, rec = _run(base, "lmi", 4)
    own = _plain(analyse(rec).summary())
    assert own["degraded_frames"]["held"] > 0 and own["frames"]["lost"] > 0
    assert _plain(analyse(with_estimator(carrier, cfg, "lmi")).summary()) == own
    # rtp compare's way (run_on_recording, scored on the carrier's analysis) counts the same frames
    scored = run_on_recording(carrier, cfg, "lmi").scored(analyse(carrier))
    assert dict(zip("xyz", map(float, scored.rms_m), strict=True)) == own["rms_m"]
    assert scored.time_to(0.05) == own["time_to_5cm_s"]


def test_run_one_gives_every_estimator_its_summary_and_names_the_unavailable(tmp_path: Path, monkeypatch) -> None:
    """An estimator whose design is infeasible for the set gets its reason, the others their summaries."""
    from rt_pipeline.errors import EstimatorUnavailableError
    from rt_pipeline.study import replay

    real = replay.make_estimator

    def make(cfg, name=None):
        if name == "scheduled":
            raise EstimatorUnavailableError("scheduled: no common Lyapunov matrix (made so for this test)")
        return real(cfg, name)

    monkeypatch.setattr(replay, "make_estimator", make)
    summaries = run_one(_short("exp1_set1", 3.0), ("riccati", "scheduled", "lmi"), 0, tmp_path, keep=False)
    assert summaries[0]["estimator"] == "riccati" and summaries[2]["estimator"] == "lmi"
    assert summaries[0]["rms_m"] != summaries[2]["rms_m"]
    assert summaries[1] == {"unavailable": "scheduled: no common Lyapunov matrix (made so for this test)"}
    assert not list(tmp_path.iterdir())  # nothing kept
