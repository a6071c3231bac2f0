"""The workstation's tracker as the config sets it up (``[tracker]``, the camera's size and Kc, the scene's depth and
the depth bounds): the marker tracker (``tracker.mode = "marker"``) or the corner tracker (``"corner"``)."""

from __future__ import annotations

from dataclasses import replace
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from rt_pipeline.core.vision.corner_tracker import CornerTracker, CornerTrackerConfig
from rt_pipeline.core.vision.tracker import (
    MarkerTracker,
    TrackerConfig,
    TrackResult,
    marker_ring_px,
    trackable_depth_m,
)
from rt_pipeline.experiment.config import ExperimentConfig


class Tracker(Protocol):
    """What the workstation and replay use of a tracker: ``update`` once per frame, ``normalise`` through Kc."""

    def update(self, frame_image: NDArray | None, t_ns: int) -> TrackResult: ...

    def normalise(self, u: float, v: float) -> tuple[float, float]: ...

    @property
    def counters(self) -> dict[str, int]: ...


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


def corner_tracker_config(cfg: ExperimentConfig) -> CornerTrackerConfig:
    """The corner tracker's settings: frame size from ``[camera]``, ``tracker.seed_px``, ``tracker.seed_window_px``,
    ``tracker.window_px``, ``tracker.pyramid_levels`` and ``tracker.fb_threshold_px``; the rest its defaults."""
    t = cfg.tracker
    return CornerTrackerConfig(width_px=cfg.camera.width_px, height_px=cfg.camera.height_px,
                               seed_px=(float(t.seed_px[0]), float(t.seed_px[1])), seed_window_px=t.seed_window_px,
                               window_px=t.window_px, pyramid_levels=t.pyramid_levels,
                               fb_threshold_px=t.fb_threshold_px)


def make_tracker(cfg: ExperimentConfig) -> Tracker:
    """The workstation's tracker for ``tracker.mode``: "marker", `MarkerTracker` with `tracker_config`; "corner",
    `CornerTracker` with `corner_tracker_config`. Both normalise through ``camera.K_c``; ``update(image, t_ns)``
    gives the same `TrackResult`."""
    K_c = np.array(cfg.camera.K_c)
    if cfg.tracker.mode == "corner":
        return CornerTracker(corner_tracker_config(cfg), K_c)
    return MarkerTracker(tracker_config(cfg), K_c)


def check_tracker(cfg: ExperimentConfig) -> str | None:
    """One line saying why the tracker cannot see the marker as configured, or None if it can.

    The marker's quiet zone of radius R images to (fu R / Z, fv R / Z) px through ``camera.K_c`` (Eq. 2-13); the
    tracker measures it only where that is at least ``TrackerConfig.min_ring_px`` and fits in the frame. Names
    ``scene.camera_height_m`` if the depth at t = 0 is outside that, else ``bounds.depth_m`` if no depth within
    the bounds is inside it. The tracker itself never raises for this: it reports LOST on such frames. None in
    corner mode (``tracker.mode = "corner"``), which has no marker size to check.
    """
    if cfg.tracker.mode == "corner":
        return None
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


class TrackingNotices:
    """The workstation's lines about its tracking, so that a target the tracker cannot see is said once, not
    flooded: ``note(seq, t_ns, result)`` per frame gives the line to print, or None.

    - The first untracked frame of a loss episode (a run of untracked frames: LOST, NO_FRAME or BAD_FRAME, from
      the start or after a tracked frame) gives a line for episodes 1, 10, 100, ... (powers of ten): the frame's
      seq and time (since the first frame noted: frame times are on the source's clock, CLOCK_MONOTONIC or the
      lockstep runtime's epoch), the tracker's reason, the episode's number and what to check (the target in view, its
      lighting, the marker of docs/marker.svg, ``tracker.mode``). Every other untracked frame is only counted
      (the workstation's books: ``lost``).
    - The first tracked frame of the run gives a line with its pixel; so does the first tracked frame after an
      episode that had a line.

    Counters: ``episodes`` (loss episodes so far), ``lines`` (lines given).
    """

    def __init__(self, cfg: ExperimentConfig) -> None:
        t = cfg.tracker
        self.corner = t.mode == "corner"
        self.target = "corner" if self.corner else "marker"
        if self.corner:
            seed = ", ".join(f"{x:g}" for x in t.seed_px)
            self.advice = (f"check that the target is in view, evenly lit and in focus, and that its corner is within "
                           f"tracker.seed_window_px = {t.seed_window_px} px of tracker.seed_px = [{seed}] in the "
                           f"first frame (tracker.mode = 'corner'; 'marker' tracks the printed marker of "
                           f"docs/marker.svg)")
        else:
            self.advice = ("check that the marker is in view and whole, evenly lit without glare, and is the one of "
                           "docs/marker.svg printed at 100 % (tracker.mode = 'marker'; for footage without it set "
                           "tracker.mode = 'corner' and tracker.seed_px)")
        self.episodes = 0
        self.lines = 0
        self._found = False
        self._in_loss = False
        self._said_loss = False  # the current episode had a line
        self._untracked = 0  # frames of the current episode
        self._t_first_ns: int | None = None  # the first frame's time: frame times are on the source's clock

    def note(self, seq: int, t_ns: int, result: TrackResult) -> str | None:
        """The line this frame's result calls for, or None (see the class)."""
        if self._t_first_ns is None:
            self._t_first_ns = t_ns
        at = f"frame {seq} (t = {(t_ns - self._t_first_ns) * 1e-9:.3f} s since the first frame)"
        line = None
        if result.ok:
            if not self._found or (self._in_loss and self._said_loss):
                u, v = result.pixel
                after = f" after {self._untracked} untracked frames" if self._untracked else ""
                again = "tracked again" if self._found else "found"
                line = f"workstation: {self.target} {again} in {at} at pixel ({u:.1f}, {v:.1f}){after}"
            self._found = True
            self._in_loss = self._said_loss = False
            self._untracked = 0
        else:
            if not self._in_loss:
                self._in_loss = True
                self.episodes += 1
                self._said_loss = _power_of_ten(self.episodes)
                if self._said_loss:
                    what = "not found" if not self._found else "lost"
                    why = f", tracker: {result.reason}" if result.reason else ""
                    more = ("untracked frames are counted in the books as lost, and a line is printed for loss "
                            "episodes 1, 10, 100, ...")
                    line = (f"workstation: {self.target} {what} in {at}{why}; loss episode {self.episodes}; "
                            f"{self.advice}; {more}")
            self._untracked += 1
        if line is not None:
            self.lines += 1
        return line


def _power_of_ten(n: int) -> bool:
    while n >= 10 and n % 10 == 0:
        n //= 10
    return n == 1
