"""The workstation's marker tracker as the config sets it up (``[tracker]``, the camera's size and Kc, the scene's
depth and the depth bounds)."""

from __future__ import annotations

from dataclasses import replace

from rt_pipeline.core.vision.tracker import TrackerConfig, marker_ring_px, trackable_depth_m
from rt_pipeline.experiment.config import ExperimentConfig


def tracker_depth_range_m(cfg: ExperimentConfig) -> tuple[float, float]:
    """Depths the tracker searches: ``bounds.depth_m`` (Assumption 2.3), widened to take in
    ``scene.camera_height_m``, the depth at t = 0, should it lie outside them."""
    lo, hi = cfg.bounds.depth_m
    h = cfg.scene.camera_height_m
    return min(lo, h), max(hi, h)


def tracker_config(cfg: ExperimentConfig) -> TrackerConfig:
    """The tracker's settings: frame size from ``[camera]``, nominal depth ``scene.camera_height_m`` (template
    scale 1), depth range `tracker_depth_range_m`, and the ``[tracker]`` section."""
    t = cfg.tracker
    return TrackerConfig(width_px=cfg.camera.width_px, height_px=cfg.camera.height_px,
                         nominal_depth_m=cfg.scene.camera_height_m, depth_range_m=tracker_depth_range_m(cfg),
                         refinement=t.refinement, window_px=t.window_px, pyramid_levels=t.pyramid_levels,
                         fb_threshold_px=t.fb_threshold_px)


def check_tracker(cfg: ExperimentConfig) -> str | None:
    """One line saying why the tracker cannot see the marker as configured, or None if it can.

    The marker's quiet zone of radius R images to (fu R / Z, fv R / Z) px through ``camera.K_c`` (Eq. 2-13); the
    tracker measures it only where that is at least ``TrackerConfig.min_ring_px`` and fits in the frame. Names
    ``scene.camera_height_m`` if the depth at t = 0 is outside that, else ``bounds.depth_m`` if no depth within
    the bounds is inside it. The tracker itself never raises for this: it reports LOST on such frames.
    """
    tc = tracker_config(cfg)
    K = cfg.camera.K_c
    h = cfg.scene.camera_height_m
    if trackable_depth_m(replace(tc, depth_range_m=(h, h)), K) is None:
        u, v = marker_ring_px(K, tc.marker, h)
        return (f"scene.camera_height_m = {h:g}: the marker's quiet zone would be {u:.1f} x {v:.1f} px in radius "
                f"through camera.K_c, outside what the tracker can measure (>= {tc.min_ring_px:g} px, within the "
                f"{tc.width_px} x {tc.height_px} frame)")
    lo, hi = cfg.bounds.depth_m
    if trackable_depth_m(replace(tc, depth_range_m=(lo, hi), nominal_depth_m=min(max(h, lo), hi)), K) is None:
        return f"bounds.depth_m = [{lo:g}, {hi:g}]: the tracker can measure the marker at none of these depths"
    return None
