"""Tracking as the pipeline runs it: the config's sensor model on the camera, the config's tracker on the
workstation (KLT + cornerSubPix), over the thesis sets' camera motion: realistic errors, not perfect ones."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hw_emulators.devices.camera import sensor_model
from hw_emulators.scene.renderer import MarkerPose, SceneRenderer, pose_matrix
from rt_pipeline.core.vision.tracker import MarkerTracker
from rt_pipeline.experiment.config import load_config
from rt_pipeline.experiment.tracking import tracker_config
from rt_pipeline.launch.closed_form import make_camera, make_point

T0_S = 0.01


def tracking_errors(name: str, ideal: bool = False, n_frames: int = 270) -> np.ndarray:
    cfg = load_config(name)
    cam = dataclasses.asdict(cfg.camera)
    if ideal:
        cam.update(sensor_noise=False, motion_blur=False, optical_blur_sigma_px=0.0)
    renderer = SceneRenderer(cfg.camera.K_c_true, sensor=sensor_model(cam, seed=3))
    tracker = MarkerTracker(tracker_config(cfg), np.array(cfg.camera.K_c))
    camera, point = make_camera(cfg), None
    point = make_point(cfg, camera)

    def pose(t: float) -> np.ndarray:
        return pose_matrix(*camera.pose(t))

    def marker(t: float) -> MarkerPose:
        return MarkerPose(tuple(point.position(t, camera)))

    errors = []
    for k in range(n_frames):
        t = T0_S + k / cfg.camera.frame_rate_hz
        result = tracker.update(renderer.render(round(t * 1e9), pose, marker, seq=k).image, round(t * 1e9))
        assert result.ok, (k, result.reason)
        errors.append(np.subtract(result.pixel, renderer.marker_pixel(pose(t), marker(t))))
    return np.array(errors)


def rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


@pytest.mark.parametrize("name", ["exp1_set2", "exp2_set1"])
def test_default_sensor_model_gives_realistic_tracking_errors(name: str) -> None:
    assert 0.1 <= rms(tracking_errors(name)) <= 1.0


def test_ideal_sensor_and_lens_track_under_a_tenth_of_a_pixel() -> None:
    assert rms(tracking_errors("exp1_set2", ideal=True)) < 0.1
