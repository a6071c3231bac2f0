"""Kc from an emulated static-point run (Sections 2.3, 5.1): rendered frames, tracker, correspondences, Eq. 2-15."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hw_emulators.scene.renderer import MarkerPose, SceneRenderer, SensorModel, pose_matrix
from rt_pipeline import cli
from rt_pipeline.core.model import synthetic as syn
from rt_pipeline.core.vision.calibration_data import (
    build_correspondences,
    calibrate_from_run,
    normalised_from_camera_points,
)
from rt_pipeline.core.vision.tracker import MarkerTracker, TrackerConfig, TrackQuality
from rt_pipeline.experiment.config import load_config
from rt_pipeline.io.correspondences import read_correspondences, write_correspondences_csv
from rt_pipeline.launch.closed_form import make_camera, make_point

T0_S = 0.01


@pytest.fixture(scope="module")
def static_run() -> dict:
    """Experiment I, set 1: render with the TRUE intrinsics, track, keep the robots' ground truth."""
    cfg = load_config("exp1_set1")
    camera = make_camera(cfg)
    point = make_point(cfg, camera)
    renderer = SceneRenderer(cfg.camera.K_c_true, sensor=SensorModel())
    tracker = MarkerTracker(TrackerConfig(), K_c=cfg.camera.K_c)
    n = round(cfg.experiment.duration_s * cfg.camera.frame_rate_hz)
    times = T0_S + np.arange(n) / cfg.camera.frame_rate_hz
    truth = syn.sample(camera, point, times)  # r = R^T (p - c), the ground truth of Section 5.1

    def pose(t: float) -> np.ndarray:
        R, c = camera.pose(t)
        return pose_matrix(R, c)

    def marker(t: float) -> MarkerPose:
        return MarkerPose(tuple(point.position(t, camera)))

    pixels = np.full((n, 2), np.nan)
    quality = np.zeros(n, dtype=int)
    for k, t in enumerate(times):
        frame = renderer.render(round(t * 1e9), pose, marker, seq=k)
        res = tracker.update(frame.image, frame.t_exposure_mid_ns)
        quality[k] = res.quality
        if res.ok:
            pixels[k] = res.pixel
    return {"cfg": cfg, "m": normalised_from_camera_points(truth.r), "pixels": pixels, "quality": quality,
            "times": times}


def test_calibration_recovers_the_true_intrinsics(static_run):
    cfg = static_run["cfg"]
    result, corr = calibrate_from_run(static_run["m"], static_run["pixels"], static_run["quality"])
    K_true = np.array(cfg.camera.K_c_true)
    f, af, cx, cy = result.theta
    err = np.array([f - K_true[0, 0], af - K_true[1, 1], cx - K_true[0, 2], cy - K_true[1, 2]])
    assert np.all(np.abs(err) < 2.0), err
    # the configured (calibrated) Kc differs from the true one by more than that: there was something to recover
    K_cfg = np.array(cfg.camera.K_c)
    assert np.max(np.abs(K_cfg - K_true)) > 5.0
    assert corr.n == np.count_nonzero(static_run["quality"] == TrackQuality.TRACKED)
    assert corr.dropped_quality == 1  # the first frame is ACQUIRED, not TRACKED
    assert result.residual_rms_px < 0.5


def test_correspondences_csv_is_what_rtp_calibrate_reads(static_run, tmp_path: Path, capsys):
    corr = build_correspondences(static_run["m"], static_run["pixels"], static_run["quality"])
    path = write_correspondences_csv(tmp_path / "sub" / "corr.csv", corr, frame_times_s=static_run["times"])
    header = path.read_text().splitlines()[0].split(",")
    assert header[:4] == ["m1", "m2", "u", "v"] and "frame" in header and "t_s" in header
    m, pixels = read_correspondences(str(path))
    assert np.array_equal(m, corr.m) and np.array_equal(pixels, corr.pixels)  # lossless round trip
    out_json = tmp_path / "k.json"
    assert cli.main(["calibrate", str(path), "--json", str(out_json)]) == 0
    K = np.array(json.loads(out_json.read_text())["K_c"])
    assert np.allclose(K, np.array(static_run["cfg"].camera.K_c_true), atol=2.0)
    assert "correspondences" in capsys.readouterr().out


def test_only_tracked_finite_frames_are_kept():
    m = np.array([[0.1, 0.2], [0.2, 0.1], [np.nan, 0.0], [0.3, 0.3], [0.0, 0.1]])
    px = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0], [np.nan, np.nan], [7.0, 8.0]])
    q = [TrackQuality.TRACKED, TrackQuality.ACQUIRED, TrackQuality.TRACKED, TrackQuality.LOST,
         TrackQuality.TRACKED]
    c = build_correspondences(m, px, q)
    assert c.frame_index.tolist() == [0, 4]
    assert np.array_equal(c.pixels, px[[0, 4]]) and np.array_equal(c.m, m[[0, 4]])
    assert (c.dropped_quality, c.dropped_non_finite) == (2, 1)
    both = build_correspondences(m, px, q, keep=(TrackQuality.TRACKED, TrackQuality.ACQUIRED))
    assert both.frame_index.tolist() == [0, 1, 4]
    with pytest.raises(ValueError, match="need m_true"):
        build_correspondences(m[:3], px, q)
    with pytest.raises(ValueError, match="depth Z"):
        normalised_from_camera_points([[0.0, 0.0, -1.0]])
