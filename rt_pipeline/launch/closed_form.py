"""The estimator alone on closed-form camera and target motion (``rtp simulate``): no robots, no images.

The camera moves with the config's twist from its start above the table, the target as ``object_motion`` says
(``rt_pipeline.core.model.synthetic``: exact poses for a constant twist, a fine-step integral otherwise); the
target is projected at the frame rate and the estimator runs on those measurements, so that a gain design can
be judged without the emulated lab.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rt_pipeline.core.metrics import rms_per_axis, time_to_converge
from rt_pipeline.core.model import synthetic as syn
from rt_pipeline.core.model.perspective import normalise, project
from rt_pipeline.core.observers.interface import Estimator, ObserverStatus
from rt_pipeline.experiment.config import ExperimentConfig
from rt_pipeline.experiment.estimators import make_estimator


def make_camera(cfg: ExperimentConfig) -> syn.CameraTrajectory:
    c0 = (0.0, 0.0, cfg.scene.camera_height_m)
    cm = cfg.camera_motion
    if cm.is_constant:
        return syn.ConstantTwistCamera(tuple(cm.linear_mps), tuple(cm.angular_radps), c0=c0)
    return syn.SampledCamera(cm.twist, cfg.experiment.duration_s + 0.1, dt=1e-3, c0=c0)


def make_point(cfg: ExperimentConfig, camera: syn.CameraTrajectory | None = None) -> syn.PointMotion:
    """The target's world motion; it starts at scene.target_start_in_camera_m on the table plane."""
    X0, Y0 = cfg.scene.target_start_in_camera_m
    start = np.array([0.0, 0.0, cfg.scene.camera_height_m]) + syn.DOWNWARD @ np.array(
        [X0, Y0, cfg.scene.camera_height_m]
    )
    om = cfg.object_motion
    if om.kind == "static":
        return syn.StaticPoint(tuple(start))
    if om.kind == "line":
        # the direction is given in the camera's axes at t = 0 (as the emulators read it)
        direction = tuple(syn.DOWNWARD @ np.array([om.direction[0], om.direction[1], 0.0]))
        return syn.WorldLine(tuple(start), direction, om.amplitude_m, om.period_s)
    if om.kind == "camera_axis":
        k = 2.0 * math.pi / om.period_s
        amplitude = om.amplitude_m
        return syn.CameraAxisMotion(start, lambda t: amplitude * k * math.cos(k * t),
                                    camera if camera is not None else make_camera(cfg),
                                    cfg.experiment.duration_s + 0.1)
    center = start - om.radius_m * np.array([1.0, 0.0, 0.0])
    rate = om.radius_rate_mps if om.kind == "spiral" else 0.0
    return syn.SpiralPoint(tuple(center), om.radius_m, rate, 0.0, om.angular_rate_radps)


@dataclass(frozen=True)
class SyntheticRun:
    """A closed-form run: truth and estimate at each frame time, and its metrics."""

    t: np.ndarray
    r_true: np.ndarray
    r_hat: np.ndarray
    u: np.ndarray
    status: np.ndarray
    settle_s: float
    pixel_noise_px: float

    @property
    def error(self) -> np.ndarray:
        return self.r_hat - self.r_true

    @property
    def rms_m(self) -> np.ndarray:
        return rms_per_axis(self.t, self.error, self.settle_s)

    def time_to(self, threshold_m: float) -> float:
        return time_to_converge(self.t, np.linalg.norm(self.error, axis=1), threshold_m)


def run_synthetic(cfg: ExperimentConfig, estimator: Estimator | None = None, seed: int = 0,
                  pixel_noise_px: float | None = None, ideal: bool = False,
                  duration_s: float | None = None) -> SyntheticRun:
    """Run the estimator (default: the config's, ``make_estimator``) on the config's camera and target motion,
    measured at the frame rate.

    ``ideal``: y is the exact state (no pixels). Otherwise the point is projected with the true intrinsics
    (camera.K_c_true), Gaussian pixel noise is added, and the workstation normalises with camera.K_c, so the
    intrinsics mismatch of a real camera is present. The estimator gets the exact camera twist.
    """
    duration = cfg.experiment.duration_s if duration_s is None else duration_s
    camera = make_camera(cfg)
    point = make_point(cfg, camera)
    n = math.floor(duration * cfg.camera.frame_rate_hz + 1e-9) + 1
    times = np.arange(n) / cfg.camera.frame_rate_hz
    truth = syn.sample(camera, point, times)
    if ideal:
        y = truth.x[:, :2].copy()
        noise = 0.0
    else:
        noise = cfg.camera.pixel_noise_px if pixel_noise_px is None else pixel_noise_px
        rng = np.random.default_rng(seed)
        pixels = project(cfg.camera.K_c_true, truth.r) + noise * rng.standard_normal((n, 2))
        y = normalise(cfg.camera.K_c, pixels)
    observer = make_estimator(cfg) if estimator is None else estimator
    observer.reset(0.0, y[0], 1.0 / cfg.observer.initial_depth_m)
    r_hat = np.full((n, 3), np.nan)
    status = np.zeros(n, dtype=int)
    r_hat[0] = observer.position
    twist = cfg.camera_motion.twist
    for k in range(1, n):
        status[k] = observer.update(float(times[k]), (float(y[k, 0]), float(y[k, 1])), twist)
        if status[k] >= ObserverStatus.OK:
            r_hat[k] = observer.position
    return SyntheticRun(times, truth.r, r_hat, truth.u, status, cfg.experiment.settle_s, noise)
