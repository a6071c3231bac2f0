"""The workstation's marker tracker as the config sets it up (``[tracker]``, the camera's size, the scene's depth)."""

from __future__ import annotations

from rt_pipeline.core.vision.tracker import TrackerConfig
from rt_pipeline.experiment.config import ExperimentConfig


def tracker_config(cfg: ExperimentConfig) -> TrackerConfig:
    t = cfg.tracker
    return TrackerConfig(width_px=cfg.camera.width_px, height_px=cfg.camera.height_px,
                         nominal_depth_m=cfg.scene.camera_height_m, refinement=t.refinement, window_px=t.window_px,
                         pyramid_levels=t.pyramid_levels, fb_threshold_px=t.fb_threshold_px)
