"""The workstation's lines about its tracking (``TrackingNotices``): a frame without the target gives one line on
stderr saying the frame, its time and what to check, and every further untracked frame is only counted (the books'
``lost``); the first tracked frame gives one line with its pixel; later losses give a line for loss episodes 1,
10, 100, ... only. In both tracker modes."""

from __future__ import annotations

import dataclasses
import math
import re

import cv2
import numpy as np
import pytest

from hw_emulators.scene.renderer import MarkerPose, SceneRenderer, SensorModel, pose_matrix
from rt_pipeline.core.vision.tracker import TrackQuality, TrackResult
from rt_pipeline.experiment.config import ExperimentConfig, load_config
from rt_pipeline.experiment.estimators import make_estimator
from rt_pipeline.experiment.tracking import TrackingNotices
from rt_pipeline.nodes.inputs import FrameRecord
from rt_pipeline.nodes.workstation import Workstation
from rt_pipeline.rt.lockstep import MemoryBus
from rt_pipeline.wire.messages import FrameHeader

PERIOD_NS = 33_333_333
DOWN = np.diag([1.0, -1.0, -1.0])
PIXEL = re.compile(r"at pixel \((-?[\d.]+), (-?[\d.]+)\)")


class NoInput:
    def poll(self) -> list:
        return []


@pytest.fixture(scope="module")
def cfg() -> ExperimentConfig:
    return load_config("exp1_set1")


@pytest.fixture(scope="module")
def scene(cfg: ExperimentConfig):
    """Frames of the emulated camera above the table: ``scene(k, marker=True)`` -> (record, true marker pixel)."""
    renderer = SceneRenderer(cfg.camera.K_c_true, sensor=SensorModel())
    T = pose_matrix(DOWN, (0.0, 0.0, cfg.scene.camera_height_m))

    def frame(k: int, marker: bool = True) -> tuple[FrameRecord, np.ndarray]:
        pose = MarkerPose((0.01, -0.005, 0.0) if marker else (3.0, 3.0, 0.0), 0.2)  # (3, 3) m: out of view
        image = renderer.render(k * PERIOD_NS, T, pose, seq=k).image
        return record(k, image), renderer.marker_pixel(T, pose)

    return frame


def record(k: int, image: np.ndarray) -> FrameRecord:
    h, w = image.shape
    return FrameRecord(FrameHeader(k, k * PERIOD_NS, w, h, w, FrameHeader.GREY8, 0), image, 0)


def workstation(cfg: ExperimentConfig, log=None) -> Workstation:
    return Workstation(cfg, make_estimator(cfg, "lmi"), MemoryBus(), NoInput(), NoInput(), log=log)


def test_a_frame_without_the_marker_gives_one_line_and_the_count(cfg, scene, capsys) -> None:
    ws = workstation(cfg)  # the default log: stderr
    for k in range(5):
        ws.process(scene(k, marker=False)[0])
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert captured.out == "" and len(lines) == 1, captured.err
    line = lines[0]
    assert line.startswith("workstation: marker not found in frame 0 (t = 0.000 s since the first frame)")
    for words in ("in view", "lit", "docs/marker.svg", "tracker.mode", "loss episode 1", "lost"):
        assert words in line, (words, line)
    assert ws.counters.lost == 5 and ws.counters.books()["lost"] == 5 and ws.counters.tracked == 0
    image_record, true = scene(5)
    ws.process(image_record)
    (found,) = capsys.readouterr().err.splitlines()
    assert found.startswith("workstation: marker found in frame 5 (t = 0.167 s since the first frame) at pixel (")
    assert found.endswith("after 5 untracked frames")
    u, v = map(float, PIXEL.search(found).groups())
    assert math.hypot(u - true[0], v - true[1]) < 0.2
    for k in range(6, 9):  # tracked on: no more lines
        ws.process(scene(k)[0])
    assert capsys.readouterr().err == ""
    assert ws.counters.books()["lost"] == 5 and ws.counters.tracked == 4 and ws.notices.episodes == 1


def test_losses_after_the_first_find_give_lines_for_episodes_1_and_10(cfg, scene) -> None:
    lines: list[str] = []
    ws = workstation(cfg, log=lines.append)
    ws.process(scene(0)[0])
    assert len(lines) == 1 and "marker found in frame 0" in lines[0]
    k = 1
    for _ in range(10):  # ten loss episodes of two frames, each followed by the marker again
        for marker in (False, False, True):
            ws.process(scene(k, marker=marker)[0])
            k += 1
    assert ws.notices.episodes == 10 and ws.counters.lost == 20
    assert len(lines) == 5, lines
    assert lines[1].startswith("workstation: marker lost in frame 1 (t = 0.033 s since the first frame), tracker: ")
    assert "loss episode 1;" in lines[1]
    assert lines[2].startswith("workstation: marker tracked again in frame 3 ") and "after 2 untracked" in lines[2]
    assert lines[3].startswith("workstation: marker lost in frame 28 ") and "loss episode 10;" in lines[3]
    assert lines[4].startswith("workstation: marker tracked again in frame 30 ")


def result(ok: bool, k: int) -> TrackResult:
    q, px = (TrackQuality.TRACKED, (100.0 + k, 50.0)) if ok else (TrackQuality.LOST, (math.nan, math.nan))
    return TrackResult(k, q, px, px, math.nan, math.nan, math.nan, 1.0, "" if ok else "marker not found")


def test_at_most_one_line_per_episode_and_only_for_powers_of_ten(cfg) -> None:
    notices = TrackingNotices(cfg)
    said: list[tuple[int, str]] = []
    k = 0
    for episode in range(1, 1201):
        for ok in (False, False, False, True):
            line = notices.note(k, k * PERIOD_NS, result(ok, k))
            if line is not None:
                said.append((episode, line))
            k += 1
    lost = [e for e, line in said if "marker lost in" in line or "marker not found in" in line]
    again = [e for e, line in said if "marker tracked again in" in line or "marker found in" in line]
    assert lost == [1, 10, 100, 1000] and again == [1, 10, 100, 1000]
    assert "not found" in said[0][1] and "marker found in frame 3" in said[1][1]  # never tracked before frame 3
    assert notices.episodes == 1200 and notices.lines == 8


def test_corner_mode_says_what_to_check_and_where_it_found_the_corner(cfg) -> None:
    corner = dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, mode="corner", seed_px=(320.0, 240.0)))
    lines: list[str] = []
    ws = workstation(corner, log=lines.append)
    rng = np.random.default_rng(4)
    table = 100.0 + 2.0 * rng.standard_normal((480, 640))
    table[:, :40] = 30.0  # some contrast in the frame, far from the seed
    ws.process(record(0, np.clip(table, 0, 255).astype(np.uint8)))
    assert len(lines) == 1
    assert lines[0].startswith("workstation: corner not found in frame 0 (t = 0.000 s since the first frame), "
                               "tracker: no corner near")
    assert "tracker.seed_px = [320, 240]" in lines[0] and "tracker.seed_window_px = 41" in lines[0]
    y, x = np.mgrid[0:480, 0:640]
    checker = np.where((x - 322.5) * (y - 238.5) > 0, 170.0, 20.0)
    near = (np.abs(x - 322.5) < 30) & (np.abs(y - 238.5) < 30)
    image = np.where(near, cv2.GaussianBlur(checker, (0, 0), 1.0), table)
    ws.process(record(1, np.clip(np.rint(image), 0, 255).astype(np.uint8)))
    assert len(lines) == 2
    assert lines[1].startswith("workstation: corner found in frame 1 (t = 0.033 s since the first frame) at pixel (")
    u, v = map(float, PIXEL.search(lines[1]).groups())
    assert abs(u - 322.5) < 0.15 and abs(v - 238.5) < 0.15
    assert ws.counters.lost == 1 and ws.counters.tracked == 1
