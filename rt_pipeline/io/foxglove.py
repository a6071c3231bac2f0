"""Foxglove views of a run, written into its recording beside the project's own records, so that the recording
opens in Foxglove's 3-D panel with the camera, the target and the estimate (docs/WIRE.md, "Recording").

From the lab's view of the run (the robots' ``state`` streams: the encoders' forward kinematics, the nominal
camera mount), at most ``VIEW_RATE_HZ`` per frame:

- ``/tf`` (``foxglove.FrameTransform``, JSON): ``world`` -> ``camera`` from ``rtp/puma/state`` and ``world`` ->
  ``target`` from ``rtp/two_link/state`` (translation m, rotation quaternion x, y, z, w);
- ``/estimate`` (``foxglove.PoseInFrame``, JSON): the workstation's estimate of the target in the ``camera``
  frame, from ``rtp/observer/estimate`` (frames with a finite estimate).

Time stamps are the records' ``sample_time_ns`` on the run's time base, as ``{"sec", "nsec"}``. The schemas
below are JSON Schemas of the fields Foxglove documents for these messages.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

VIEW_RATE_HZ = 30.0
TF_TOPIC = "/tf"
ESTIMATE_TOPIC = "/estimate"
WORLD, CAMERA, TARGET = "world", "camera", "target"
#: which record stream gives which frame (child of ``WORLD``)
FRAME_SOURCES = {"rtp/puma/state": CAMERA, "rtp/two_link/state": TARGET}
ESTIMATE_SOURCE = "rtp/observer/estimate"

_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_VECTOR3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUATERNION = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
FRAME_TRANSFORM_SCHEMA = {
    "title": "foxglove.FrameTransform", "type": "object",
    "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
                   "translation": _VECTOR3, "rotation": _QUATERNION}}
POSE_IN_FRAME_SCHEMA = {
    "title": "foxglove.PoseInFrame", "type": "object",
    "properties": {"timestamp": _TIME, "frame_id": {"type": "string"},
                   "pose": {"type": "object", "properties": {"position": _VECTOR3, "orientation": _QUATERNION}}}}
SCHEMAS = {TF_TOPIC: FRAME_TRANSFORM_SCHEMA, ESTIMATE_TOPIC: POSE_IN_FRAME_SCHEMA}


def timestamp(t_ns: int) -> dict:
    t_ns = max(int(t_ns), 0)
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def frame_transform(t_ns: int, parent: str, child: str, position: Sequence[float],
                    quaternion_wxyz: Sequence[float]) -> dict:
    """A ``foxglove.FrameTransform``: ``child``'s pose in ``parent`` (our quaternions are w, x, y, z)."""
    w, x, y, z = (float(v) for v in quaternion_wxyz)
    return {"timestamp": timestamp(t_ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": dict(zip("xyz", map(float, position), strict=True)),
            "rotation": {"x": x, "y": y, "z": z, "w": w}}


def pose_in_frame(t_ns: int, frame_id: str, position: Sequence[float]) -> dict:
    """A ``foxglove.PoseInFrame``: a point (identity orientation) in ``frame_id``."""
    return {"timestamp": timestamp(t_ns), "frame_id": frame_id,
            "pose": {"position": dict(zip("xyz", map(float, position), strict=True)),
                     "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}


class FoxgloveViews:
    """Turns a run's records into its Foxglove views: ``view(key, record)`` gives (topic, record) or None,
    at most ``rate_hz`` per frame (by sample time)."""

    def __init__(self, rate_hz: float = VIEW_RATE_HZ) -> None:
        self.period_ns = round(1e9 / rate_hz)
        self._next_ns: dict[str, int] = {}

    def view(self, key: str, record: dict) -> tuple[str, dict] | None:
        child = FRAME_SOURCES.get(key)
        if child is None and key != ESTIMATE_SOURCE:
            return None
        t = int(record.get("sample_time_ns", 0))
        name = child or ESTIMATE_TOPIC
        if t < self._next_ns.get(name, -1):
            return None
        if child is not None:
            out = (TF_TOPIC, frame_transform(t, WORLD, child, record["position"], record["orientation"]))
        else:
            position = record.get("position") or ()
            if len(position) != 3 or not all(isinstance(v, float) and math.isfinite(v) for v in position):
                return None  # a frame without an estimate
            out = (ESTIMATE_TOPIC, pose_in_frame(t, CAMERA, position))
        self._next_ns[name] = t + self.period_ns
        return out
