"""Correspondences for the camera-matrix optimisation (Eq. 2-15) from a recorded run, and Kc fitted to them.

Every ``rtp/observer/estimate`` message carries the frame's exposure mid-time t_k (``sample_time_ns``) and the
tracked pixel (u, v) (NaN, or null in the recording's JSON, when the marker was not found). For each frame with a
tracked pixel the target is placed in the camera frame at t_k,

    r = R(t_k)^T (p_obj(t_k) - p_cam(t_k)),   m = (m1, m2) = (X / Z, Y / Z) (Eq. 2-8),

with the camera's pose (R, p_cam) from the PUMA's RobotState records and the target's position p_obj from the
two-link's, each interpolated linearly to t_k (``study.analysis.relative_position``, the lab's ground truth of
the run's report). Two sources of those records (``POINT_SOURCES``):

- ``encoders``: ``rtp/puma/state`` and ``rtp/two_link/state``, the forward kinematics of the measured joints with
  the nominal camera mount: what the lab can compute, and what ``rtp reproduce`` re-estimates Kc from;
- ``truth``: ``rtp/puma/truth`` and ``rtp/two_link/truth``, the emulator's ground truth (the plant's joints, the
  real mount), so that the fit can be compared with the intrinsics the emulated camera renders with.

A frame is kept when its pixel is tracked, t_k lies within the time span of both robots' records (no
extrapolation) and Z > 0; ``core.vision.calibration_data.build_correspondences`` pairs them and
``core.vision.calibration.calibrate`` fits Kc. A recording without estimates, without a tracked frame or without
the records of the chosen source is a ``UserError`` naming the file and what it lacks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rt_pipeline.core.vision.calibration import CalibrationResult, calibrate
from rt_pipeline.core.vision.calibration_data import (
    Correspondences,
    build_correspondences,
    normalised_from_camera_points,
)
from rt_pipeline.core.vision.tracker import TrackQuality
from rt_pipeline.errors import UserError
from rt_pipeline.experiment.config import ExperimentConfig
from rt_pipeline.io.recorder import Recording
from rt_pipeline.study.analysis import relative_position
from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import Estimate

#: where the 3-D points come from: (camera pose topic, target topic) and what they are, per ``--points`` name
POINT_SOURCES: dict[str, tuple[str, str, str]] = {
    "encoders": (keys.PUMA_STATE, keys.TWO_LINK_STATE, "the encoders' forward kinematics"),
    "truth": (keys.PUMA_TRUTH, keys.TWO_LINK_TRUTH, "the emulator's ground truth"),
}


@dataclass(frozen=True)
class RecordedCorrespondences:
    """The correspondences of a recording and where they came from.

    ``correspondences.frame_index`` indexes the recording's estimates in order; ``frame_times_s`` is the exposure
    time of every estimate, s on the experiment's clock (from the run's ``t0_ns``, else from the first frame).
    ``frames``: estimates in the recording; ``tracked``: those with a tracked pixel; ``outside_states``: tracked
    frames exposed outside the time span of the robots' records; ``behind_camera``: tracked frames with Z <= 0."""

    correspondences: Correspondences
    frame_times_s: NDArray[np.float64]
    points: str
    topics: tuple[str, str]
    frames: int
    tracked: int
    outside_states: int
    behind_camera: int


def correspondences_from_recording(rec: Recording, points: str = "encoders") -> RecordedCorrespondences:
    """(m1, m2) of the target against the tracked (u, v), frame by frame, from a recording (module docstring).

    ``points``: a key of ``POINT_SOURCES``. ``UserError`` naming ``rec.path`` when the recording has no
    estimates, no frame with a tracked pixel or no records of the chosen source (all that is missing, in one
    line)."""
    if points not in POINT_SOURCES:
        raise ValueError(f"points must be one of {tuple(POINT_SOURCES)}, got {points!r}")
    camera_topic, target_topic, what = POINT_SOURCES[points]
    estimates = rec.topics.get(keys.ESTIMATE, [])
    camera, target = rec.topics.get(camera_topic, []), rec.topics.get(target_topic, [])
    n = len(estimates)
    t_ns = np.array([e["sample_time_ns"] for e in estimates], dtype=np.int64)
    pixels = np.array([e["pixel"] for e in estimates], dtype=float).reshape(n, 2)  # null (NaN): not tracked
    flags = np.array([e["flags"] for e in estimates], dtype=int)
    tracked = np.all(np.isfinite(pixels), axis=1) & (flags & Estimate.FLAG_NO_MEASUREMENT == 0)
    missing = []
    if not n:
        missing.append(f"no frames ({keys.ESTIMATE} has no messages)")
    elif not np.any(tracked):
        missing.append(f"no tracked frames (none of the {n} frames of {keys.ESTIMATE} has a tracked pixel)")
    absent = [topic for topic, records in ((camera_topic, camera), (target_topic, target)) if not records]
    if absent:
        other = [name for name, (c, t, _) in POINT_SOURCES.items()
                 if name != points and rec.topics.get(c) and rec.topics.get(t)]
        hint = f"; it has the records of points = {other[0]}" if other else ""
        missing.append(f"no robot states {' and '.join(absent)} (points = {points}: {what}){hint}")
    if missing:
        raise UserError(f"{rec.path}: nothing to calibrate from: " + "; ".join(missing))
    t0 = rec.run.get("t0_ns")
    t0 = int(t0) if isinstance(t0, int) else int(t_ns[0])
    frame_times_s = (t_ns - t0) / 1e9
    spans = [np.array([s["sample_time_ns"] for s in records], dtype=np.int64) for records in (camera, target)]
    inside = (t_ns >= max(s.min() for s in spans)) & (t_ns <= min(s.max() for s in spans))
    r = relative_position(camera, target, t_ns.astype(float))
    in_front = r[:, 2] > 0.0
    m = np.full((n, 2), np.nan)
    usable = inside & in_front
    m[usable] = normalised_from_camera_points(r[usable])
    quality = np.where(tracked, TrackQuality.TRACKED, TrackQuality.LOST)
    c = build_correspondences(m, pixels, quality)
    if not c.n:
        raise UserError(f"{rec.path}: nothing to calibrate from: none of the {int(np.sum(tracked))} tracked frames "
                        f"was exposed within the time span of {camera_topic} and {target_topic} with the target in "
                        "front of the camera")
    return RecordedCorrespondences(c, frame_times_s, points, (camera_topic, target_topic), n,
                                   int(np.sum(tracked)), int(np.sum(tracked & ~inside)),
                                   int(np.sum(tracked & inside & ~in_front)))


def calibrate_recording(rec: Recording, points: str = "encoders") -> tuple[CalibrationResult, RecordedCorrespondences]:
    """Kc by Eq. 2-15 from a recording: ``correspondences_from_recording``, then ``calibrate``. ``UserError``
    naming the file when the correspondences do not determine Kc (fewer than two distinct m1 or m2)."""
    found = correspondences_from_recording(rec, points)
    c = found.correspondences
    try:
        return calibrate(c.m, c.pixels), found
    except ValueError as exc:
        raise UserError(f"{rec.path}: {c.n} correspondences (points = {points}): {exc}") from None


def emulated_camera(cfg: ExperimentConfig) -> bool:
    """Whether the run's frames came from the emulated camera, which renders with ``camera.K_c_true`` (an external
    camera device, or frames grabbed elsewhere than from the bus, have intrinsics of their own)."""
    return cfg.devices.camera != "external" and cfg.camera.source_url.startswith("zenoh:")
