"""A recording's frames exported (``rtp frames``) and replayed through a frame source (``rtp replay --frames``):
the same estimates as the recording's own replay, through a folder of PNG files and through a lossless video;
a source that is refused is one line and exit status 2."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from rt_pipeline.cli import main
from rt_pipeline.experiment.config import load_config
from rt_pipeline.io.recorder import FRAME_TOPIC, read_recording
from rt_pipeline.launch.lockstep import EPOCH_NS, run_lockstep
from rt_pipeline.study.replay import ReplayResult, replay

DURATION_S = 3.0
FRAMES = round(DURATION_S * 30) + 1


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """A short lockstep run whose config paces a file source by its time stamps (what `rtp replay --frames`
    takes from the recording)."""
    cfg = load_config("exp2_set3")
    cfg = dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=DURATION_S),
                              camera=dataclasses.replace(cfg.camera, source_pacing="timestamps"))
    path = tmp_path_factory.mktemp("run") / "run.mcap"
    run_lockstep(cfg, seed=4, recording=path)
    return path


@pytest.fixture(scope="module")
def own_replay(recording: Path) -> ReplayResult:
    result = replay(read_recording(recording))
    assert result.identical_to_recorded and len(result.estimates) == FRAMES
    return result


@pytest.fixture(scope="module")
def exported(recording: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export") / "frames"
    assert main(["frames", str(recording), "--out", str(out)]) == 0
    return out


def assert_same_estimates(result: ReplayResult, own: ReplayResult, identical: bool = True) -> None:
    assert [t for t, _ in result.estimates] == [t for t, _ in own.estimates] if identical else \
        len(result.estimates) == len(own.estimates)
    a = np.array([p for _, p in result.estimates], dtype=float)
    b = np.array([p for _, p in own.estimates], dtype=float)
    for axis in range(3):  # within 1 mm per axis
        np.testing.assert_allclose(a[:, axis], b[:, axis], rtol=0, atol=1e-3, equal_nan=True)
    assert result.identical_to_recorded is identical


def test_the_export_is_lossless_png_with_stamps_since_the_runs_start(recording: Path, exported: Path) -> None:
    rec = read_recording(recording)
    assert rec.run["t0_ns"] == EPOCH_NS
    with (exported / "timestamps.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == FRAMES and list(rows[0]) == ["file", "t_ns", "seq"]
    for row, (meta, image) in zip(rows, rec.frames(), strict=True):
        assert int(row["t_ns"]) == meta["sample_time_ns"] - EPOCH_NS and int(row["seq"]) == meta["seq"]
        assert np.array_equal(cv2.imread(str(exported / row["file"]), cv2.IMREAD_UNCHANGED), image)  # lossless
    assert [int(r["t_ns"]) for r in rows[:3]] == [0, 33_333_333, 66_666_666]  # frame k at k frame periods


def test_a_folder_of_exported_frames_replays_to_the_same_estimates(recording: Path, exported: Path,
                                                                   own_replay: ReplayResult, tmp_path: Path) -> None:
    rec = read_recording(recording, skip=(FRAME_TOPIC,))  # the recorded pixels are not needed
    for pacing in ("timestamps", "rate"):  # a lockstep run drops no frame: frame k is at k periods either way
        result = replay(rec, frames_url=f"folder:{exported}", pacing=pacing)
        assert result.frames == f"folder:{exported}" and result.source_books["out_of_order"] == 0
        assert_same_estimates(result, own_replay)
    out = tmp_path / "replay.json"
    assert main(["replay", str(recording), "--frames", f"folder:{exported}", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["frames"] == FRAMES and report["identical"] is True and report["max_difference_m"] == 0.0


def test_a_lossless_video_of_the_frames_replays_to_the_same_estimates(recording: Path, own_replay: ReplayResult,
                                                                      tmp_path: Path) -> None:
    video = tmp_path / "frames.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (640, 480), isColor=False)
    assert writer.isOpened(), "opencv-python-headless writes FFV1 (lossless) in AVI"
    for _, image in read_recording(recording).frames():
        writer.write(np.ascontiguousarray(image))
    writer.release()
    rec = read_recording(recording, skip=(FRAME_TOPIC,))
    # rate: frame k at k * round(1e9 / 30) ns, the recording's own stamps: identical
    assert_same_estimates(replay(rec, frames_url=f"opencv:{video}", pacing="rate"), own_replay)
    # timestamps: the AVI's time base is 1/30 s, so frame k is at round(k / 30 s) ns, up to 30 ns from the
    # recording's stamps: the estimates agree to far better than 1 mm, though not bit for bit
    result = replay(rec, frames_url=f"opencv:{video}", pacing="timestamps")
    assert max(abs(t - u) for (t, _), (u, _) in zip(result.estimates, own_replay.estimates, strict=True)) <= 100
    assert_same_estimates(result, own_replay, identical=False)
    assert result.max_difference_m < 1e-4


def test_a_refused_frame_source_is_one_line_and_exit_2(recording: Path, exported: Path, tmp_path: Path,
                                                       capsys) -> None:
    small = tmp_path / "small"
    small.mkdir()
    cv2.imwrite(str(small / "f0.png"), np.zeros((240, 320), np.uint8))
    assert main(["replay", str(recording), "--frames", f"folder:{small}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "320x240" in err and "camera.source_resize" in err and f"folder:{small}" in err
    # the recording's pacing is "timestamps": a folder without them is refused too
    assert main(["replay", str(recording), "--frames", f"folder:{exported}?timestamps={tmp_path / 'none.csv'}"]) == 2
    assert "cannot open timestamps CSV" in capsys.readouterr().err
    # an export into a folder that already holds images would mix two footages
    assert main(["frames", str(recording), "--out", str(exported)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "choose an empty folder" in err
