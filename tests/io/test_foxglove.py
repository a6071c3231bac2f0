"""The recording's Foxglove views: /tf (foxglove.FrameTransform) for the camera and the target in the world,
/estimate (foxglove.PoseInFrame) in the camera frame, read back with the mcap library alone, so that Foxglove's
3-D panel shows the camera, the true target and the estimate where they are."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from rt_pipeline.experiment.config import load_config
from rt_pipeline.io.foxglove import FoxgloveViews, frame_transform
from rt_pipeline.launch.lockstep import run_lockstep


def test_a_transform_keeps_the_quaternion_and_the_views_keep_to_their_rate():
    tf = frame_transform(1_500_000_001, "world", "camera", (1.0, 2.0, 3.0), (0.5, 0.1, 0.2, 0.3))
    assert tf["timestamp"] == {"sec": 1, "nsec": 500_000_001}
    assert tf["rotation"] == {"x": 0.1, "y": 0.2, "z": 0.3, "w": 0.5}  # ours w, x, y, z; Foxglove's x, y, z, w
    views = FoxgloveViews(rate_hz=30.0)
    state = {"position": (0.0, 0.0, 0.0), "orientation": (1.0, 0.0, 0.0, 0.0)}
    kept = [t for t in range(0, 1_000_000_000, 1_000_000)  # 1 kHz for 1 s
            if views.view("rtp/puma/state", state | {"sample_time_ns": t}) is not None]
    assert len(kept) == 30 and kept[0] == 0
    assert views.view("rtp/observer/estimate", {"sample_time_ns": 5, "position": (float("nan"), 0.0, 1.0)}) is None
    assert views.view("rtp/camera/health", {"sample_time_ns": 5}) is None


def _quat_matrix(q: dict) -> np.ndarray:
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_a_recording_opens_with_the_camera_the_target_and_the_estimate_in_their_frames(tmp_path: Path):
    cfg = load_config("exp1_set1")
    path = tmp_path / "run.mcap"
    run_lockstep(cfg, seed=1, recording=path, notices=False)
    channels: dict[str, tuple[str, str, str]] = {}
    messages: dict[str, list[dict]] = defaultdict(list)
    with path.open("rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages(topics=["/tf", "/estimate"]):
            channels[channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
            record = json.loads(message.data)
            stamp = record["timestamp"]
            assert message.publish_time == stamp["sec"] * 10**9 + stamp["nsec"]
            messages[channel.topic].append(record)
    assert channels == {"/tf": ("foxglove.FrameTransform", "jsonschema", "json"),
                        "/estimate": ("foxglove.PoseInFrame", "jsonschema", "json")}
    frames = defaultdict(list)
    for tf in messages["/tf"]:
        assert tf["parent_frame_id"] == "world"
        frames[tf["child_frame_id"]].append(tf)
    duration = cfg.experiment.duration_s
    for child in ("camera", "target"):  # 30 Hz over the run and the robots' pre- and post-rolls
        assert 30 * duration <= len(frames[child]) <= 30 * (duration + 8), (child, len(frames[child]))
    estimates = messages["/estimate"]
    assert {e["frame_id"] for e in estimates} == {"camera"} and len(estimates) >= 25 * duration

    def at(child: str, t_ns: int) -> dict:
        times = np.array([f["timestamp"]["sec"] * 10**9 + f["timestamp"]["nsec"] for f in frames[child]])
        return frames[child][int(np.argmin(np.abs(times - t_ns)))]

    last = estimates[-1]  # converged: the estimate sits on the target as the transforms place it
    t = last["timestamp"]["sec"] * 10**9 + last["timestamp"]["nsec"]
    camera, target = at("camera", t), at("target", t)
    p_cam, p_target = (np.array([f["translation"][k] for k in "xyz"]) for f in (camera, target))
    in_camera = _quat_matrix(camera["rotation"]).T @ (p_target - p_cam)
    estimate = np.array([last["pose"]["position"][k] for k in "xyz"])
    assert np.linalg.norm(in_camera - estimate) < 0.02, (in_camera, estimate)
