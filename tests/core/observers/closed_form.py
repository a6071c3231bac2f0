"""The closed-form scenarios the estimator tests share: a set's motion sampled at its frame times, measurements
as ``run_synthetic`` makes them, and the workstation's loop around an estimator."""

from __future__ import annotations

import math

import numpy as np

from rt_pipeline.core.model import synthetic as syn
from rt_pipeline.core.model.perspective import normalise, project
from rt_pipeline.core.observers.interface import ObserverStatus
from rt_pipeline.experiment.config import load_config
from rt_pipeline.launch.closed_form import make_camera, make_point


def scenario(name: str, n_frames: int | None = None):
    cfg = load_config(name)
    camera = make_camera(cfg)
    n = n_frames or math.floor(cfg.experiment.duration_s * cfg.camera.frame_rate_hz + 1e-9) + 1
    truth = syn.sample(camera, make_point(cfg, camera), np.arange(n) / cfg.camera.frame_rate_hz)
    return cfg, truth


def measurements(cfg, truth, seed: int, mismatch: bool = True) -> np.ndarray:
    """As run_synthetic makes them: projected with K_c_true (or K_c), pixel noise, normalised with K_c."""
    rng = np.random.default_rng(seed)
    K_true = cfg.camera.K_c_true if mismatch else cfg.camera.K_c
    pixels = project(K_true, truth.r) + cfg.camera.pixel_noise_px * rng.standard_normal((truth.t.size, 2))
    return normalise(cfg.camera.K_c, pixels)


def run_estimator(estimator, t, y, velocity, x3_hat0: float, truth_x=None):
    """The workstation's loop, the same for the UIO and the EKF: reset once, update per frame, read position."""
    estimator.reset(float(t[0]), y[0], x3_hat0)
    r_hat = np.full((t.size, 3), np.nan)
    r_hat[0] = estimator.position
    nees = np.full(t.size, np.nan)
    for k in range(1, t.size):
        status = estimator.update(float(t[k]), (float(y[k, 0]), float(y[k, 1])), velocity)
        assert status >= ObserverStatus.OK, status
        r_hat[k] = estimator.position
        if truth_x is not None:
            e = np.array(estimator.x_hat) - truth_x[k]
            nees[k] = e @ np.linalg.solve(estimator.covariance[:3, :3], e)
    return r_hat, nees
