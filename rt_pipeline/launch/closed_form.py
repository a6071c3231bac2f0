"""The estimator alone on closed-form camera and target motion (``rtp simulate``): no robots, no images.

The camera moves with the config's twist from its start above the table, the target as ``object_motion`` says
(``rt_pipeline.core.model.synthetic``: exact poses for a constant twist, a fine-step integral otherwise); the
target is projected at the frame rate and the estimator runs on those measurements, so that a gain design can
be judged without the emulated lab.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np

from rt_pipeline.core.metrics import rms_per_axis, time_to_converge
from rt_pipeline.core.model import synthetic as syn
from rt_pipeline.core.model.perspective import normalise, project
from rt_pipeline.core.observers.interface import Estimator, ObserverStatus
from rt_pipeline.errors import ConfigError
from rt_pipeline.experiment.config import ExperimentConfig
from rt_pipeline.experiment.estimators import make_estimator
from rt_pipeline.rt import cache as disk_cache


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
    try:
        truth = syn.sample(camera, point, times)
    except ValueError:  # Z <= 0 somewhere: the camera passes the table plane or turns away from the target
        raise ConfigError(cfg.source, "camera_motion", "the target does not stay in front of the camera over the "
                          f"run ({duration:g} s): the motion takes the camera through the table plane or turns it "
                          "away") from None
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


#: the estimator a prediction assumes: the project's default, the best the pipeline runs on a given motion
PREDICTION_ESTIMATOR = "riccati"
#: a prediction covers the run's duration, up to this (s): long enough to tell a weakly observable motion
PREDICTION_HORIZON_S = 60.0
#: converged: below the threshold and held there this long (s)
HOLD_S = 1.0


@dataclass(frozen=True)
class ConvergencePrediction:
    """How fast the depth can converge on the config's nominal motion, before a run (``predict_convergence``).

    ``time_to_5cm_s``/``time_to_2cm_s``: when |e| comes below 5 cm / 2 cm and stays there for ``HOLD_S`` (or to
    the end): the convergence of the initial depth error (None: not within the horizon; whether it stays there to
    the end is the run's steady state);
    ``rate_per_s``: the mean exponential rate ln(|e(0)| / 5 cm) / time_to_5cm_s (None when 5 cm is not reached);
    ``final_error_m``: |e| at the end of the horizon (the run's duration, at most ``PREDICTION_HORIZON_S``)."""

    estimator: str
    pixel_noise_px: float
    horizon_s: float
    initial_error_m: float
    final_error_m: float
    time_to_5cm_s: float | None
    time_to_2cm_s: float | None
    rate_per_s: float | None
    duration_s: float

    @property
    def too_slow(self) -> bool:
        """5 cm is not reached within the run's duration: the depth is barely observable on this motion."""
        return self.time_to_5cm_s is None or self.time_to_5cm_s > self.duration_s

    def text(self) -> str:
        if self.time_to_5cm_s is None:
            when = f"not within {self.horizon_s:g} s"
        else:
            rate = f" (mean rate {self.rate_per_s:.2f} 1/s)" if self.rate_per_s is not None else ""
            when = f"from {self.time_to_5cm_s:.2f} s{rate}"
        return (f"predicted depth convergence ({self.estimator}, nominal motion, {self.pixel_noise_px:g} px noise): "
                f"|e| {self.initial_error_m:.3f} m -> {self.final_error_m:.4f} m by {self.horizon_s:g} s; "
                f"below 5 cm {when}")

    def to_dict(self) -> dict:
        return {"estimator": self.estimator, "pixel_noise_px": self.pixel_noise_px, "horizon_s": self.horizon_s,
                "initial_error_m": self.initial_error_m, "final_error_m": self.final_error_m,
                "time_to_5cm_s": self.time_to_5cm_s, "time_to_2cm_s": self.time_to_2cm_s,
                "rate_per_s": self.rate_per_s, "duration_s": self.duration_s, "too_slow": self.too_slow}


@functools.lru_cache(maxsize=32)  # a study analyses many runs of one config: predicted once
def predict_convergence(cfg: ExperimentConfig) -> ConvergencePrediction:
    """The default estimator on the config's closed-form motion with its pixel noise (``camera.pixel_noise_px``)
    and intrinsics mismatch (``run_synthetic``, seed 0), over the run's duration (at most
    ``PREDICTION_HORIZON_S``): how fast the configured velocities make the depth observable. Raises
    ``EstimatorUnavailableError`` where the default estimator cannot be built for the config, ``ConfigError`` where
    the target does not stay in front of the camera. Kept on disk under the config and the code (``rt.cache``):
    a moving target's path alone takes about a second to integrate."""
    name = disk_cache.key("convergence prediction", cfg.to_dict())
    return disk_cache.kept("prediction", name, lambda: _predict_convergence(cfg), ConvergencePrediction)


def _predict_convergence(cfg: ExperimentConfig) -> ConvergencePrediction:
    duration = cfg.experiment.duration_s
    horizon = min(duration, PREDICTION_HORIZON_S)
    short = _with_duration(cfg, horizon)
    run = run_synthetic(short, make_estimator(short, PREDICTION_ESTIMATOR), seed=0)
    e = np.linalg.norm(run.error, axis=1)
    e = np.where(np.isfinite(e), e, np.inf)

    def reached(threshold: float) -> float | None:
        """First frame from which |e| stays below the threshold for HOLD_S (or to the end of the horizon)."""
        above = ~(e < threshold)
        index = np.where(above, np.arange(len(e)), len(e))
        next_above = np.minimum.accumulate(index[::-1])[::-1]  # the first frame at or after k that is above
        held = ~above & (np.append(run.t, np.inf)[next_above] - run.t >= HOLD_S)
        return float(run.t[np.argmax(held)]) if held.any() else None

    t5, t2 = reached(0.05), reached(0.02)
    rate = math.log(e[0] / 0.05) / t5 if t5 and e[0] > 0.05 and math.isfinite(e[0]) else None
    return ConvergencePrediction(PREDICTION_ESTIMATOR, run.pixel_noise_px, horizon, float(e[0]), float(e[-1]),
                                 t5, t2, rate, duration)


def _with_duration(cfg: ExperimentConfig, duration_s: float) -> ExperimentConfig:
    if duration_s == cfg.experiment.duration_s:
        return cfg
    return dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=duration_s))
