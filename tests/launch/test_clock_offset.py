"""A robot PC on its own clock: the emulated PUMA stamps its serial frames on a clock 1000 s off the
workstation's (``link.emulated_clock_offset_s``), and the workstation places each sample on its own clock from
its arrival (``link.sample_clock = "arrival"``, the default). The estimates match the unshifted run's; taking
the stamps as they are (``"sender"``) leaves every frame without a velocity."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from rt_pipeline.experiment.config import load_config
from rt_pipeline.io.recorder import read_recording
from rt_pipeline.launch.lockstep import run_lockstep
from rt_pipeline.study.analysis import analyse

OFFSET_S = 1000.0


def config(offset_s: float, sample_clock: str = "arrival", duration_s: float = 3.0):
    cfg = load_config("exp2_set1")
    return dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=duration_s),
                               link=dataclasses.replace(cfg.link, emulated_clock_offset_s=offset_s,
                                                        sample_clock=sample_clock))


def estimates(path: Path) -> np.ndarray:
    return np.array([e["position"] for e in read_recording(path).topics["rtp/observer/estimate"]], dtype=float)


@pytest.fixture(scope="module")
def unshifted(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("offset") / "unshifted.mcap"
    run_lockstep(config(0.0), seed=2, recording=path)
    return path


@pytest.mark.parametrize("offset_s", [OFFSET_S])
def test_estimates_match_the_unshifted_run_within_1_mm(unshifted: Path, tmp_path: Path, offset_s: float) -> None:
    path = tmp_path / "shifted.mcap"
    run_lockstep(config(offset_s), seed=2, recording=path)
    a, b = estimates(unshifted), estimates(path)
    assert a.shape == b.shape and np.isfinite(a).all()
    assert np.nanmax(np.abs(a - b)) <= 1e-3
    summary = analyse(read_recording(path)).summary()
    assert summary["verdict"] == "ok", summary["reasons"]
    received = read_recording(path).topics["rtp/workstation/velocity"]
    sent = read_recording(path).topics["rtp/puma/velocity"]
    # each sample placed back on the run's clock: the PUMA's bus copy carries the run's clock
    assert [r["sample_time_ns"] for r in received] == [s["sample_time_ns"] for s in sent[:len(received)]]


def test_stamps_taken_as_they_are_leave_every_frame_stale(tmp_path: Path) -> None:
    path = tmp_path / "sender.mcap"
    run_lockstep(config(OFFSET_S, "sender", duration_s=2.0), seed=2, recording=path)
    rec = read_recording(path)
    summary = analyse(rec).summary()
    assert summary["verdict"] != "ok"
    assert summary["degraded_frames"]["stale"] == summary["frames"]["received"]
    # 1000 s off the workstation's clock, beyond link.sender_clock_window_s: every sample counted, none stored
    books = rec.run["counters"]["workstation"]
    assert books["velocities_off_clock"] == len(rec.topics["rtp/puma/velocity"]) > 0
    assert books["velocities"] == 0 and not rec.topics.get("rtp/workstation/velocity")
