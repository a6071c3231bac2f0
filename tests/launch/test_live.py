"""rtp run --live: a Foxglove WebSocket client written here from the protocol's documentation (JSON ops, binary
message frames: opcode 1, subscription id u32 LE, log time u64 LE, then the message) and Foxglove's protobuf
schemas (field numbers of foxglove.PoseInFrame and foxglove.RawImage), with no import of the project's code
on the client side, subscribes to a running experiment and decodes an estimate and a frame."""

from __future__ import annotations

import dataclasses
import json
import struct
import threading
from collections import defaultdict
from pathlib import Path

import pytest
from websockets.sync.client import connect

from rt_pipeline.experiment.config import load_config
from rt_pipeline.io.live import LiveView
from rt_pipeline.io.recorder import read_recording
from rt_pipeline.launch.realtime import run_realtime

pytestmark = pytest.mark.realtime


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def _fields(buf: bytes) -> dict[int, list]:
    """Protobuf wire format: field number -> values (ints for varints, bytes for the other wire types)."""
    out: dict[int, list] = defaultdict(list)
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            value, i = buf[i:i + 8], i + 8
        elif wire == 2:
            n, i = _varint(buf, i)
            value, i = buf[i:i + n], i + n
        elif wire == 5:
            value, i = buf[i:i + 4], i + 4
        else:
            raise ValueError(f"wire type {wire}")
        out[number].append(value)
    return out


def _time_ns(stamp: bytes) -> int:  # foxglove.Timestamp / google.protobuf.Timestamp: 1 sec, 2 nsec
    f = _fields(stamp)
    return f.get(1, [0])[0] * 10**9 + f.get(2, [0])[0]


def _double(f: dict, number: int) -> float:  # proto3 leaves a zero out
    return struct.unpack("<d", f[number][0])[0] if number in f else 0.0


def _pose_in_frame(payload: bytes) -> dict:  # 1 timestamp, 2 frame_id, 3 pose {1 position {1 x, 2 y, 3 z}}
    f = _fields(payload)
    position = _fields(_fields(f[3][0])[1][0])
    return {"t_ns": _time_ns(f[1][0]), "frame_id": f[2][0].decode(),
            "position": tuple(_double(position, k) for k in (1, 2, 3))}


def _raw_image(payload: bytes) -> dict:  # 1 timestamp, 2 width, 3 height, 4 encoding, 5 step, 6 data, 7 frame_id
    f = _fields(payload)
    u32 = {k: struct.unpack("<I", f[k][0])[0] for k in (2, 3, 5)}
    return {"t_ns": _time_ns(f[1][0]), "width": u32[2], "height": u32[3], "step": u32[5],
            "encoding": f[4][0].decode(), "data": f[6][0], "frame_id": f[7][0].decode()}


class _Client(threading.Thread):
    """Subscribes to /estimate and /camera/image and keeps the first few messages of each, decoded."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.got: dict[str, list[dict]] = defaultdict(list)
        self.schemas: dict[str, tuple[str, str]] = {}
        self.error: BaseException | None = None
        self.stop = threading.Event()

    def run(self) -> None:
        try:
            with connect(self.url, subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
                subscribed: dict[int, str] = {}
                while not self.stop.is_set() and not (len(self.got["/estimate"]) >= 5
                                                      and len(self.got["/camera/image"]) >= 2):
                    try:
                        message = ws.recv(timeout=0.5)
                    except TimeoutError:
                        continue
                    if isinstance(message, str):
                        op = json.loads(message)
                        if op["op"] == "advertise":
                            subscriptions = []
                            for channel in op["channels"]:
                                if channel["topic"] in ("/estimate", "/camera/image"):
                                    sub_id = len(subscribed) + 1
                                    subscribed[sub_id] = channel["topic"]
                                    self.schemas[channel["topic"]] = (channel["schemaName"], channel["encoding"])
                                    subscriptions.append({"id": sub_id, "channelId": channel["id"]})
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
                        continue
                    assert message[0] == 1  # message data
                    sub_id, log_time = struct.unpack_from("<IQ", message, 1)
                    topic = subscribed[sub_id]
                    decoded = (_pose_in_frame if topic == "/estimate" else _raw_image)(message[13:])
                    self.got[topic].append(decoded | {"log_time": log_time})
        except BaseException as exc:  # reported by the test
            self.error = exc


def test_a_running_experiment_is_served_to_a_foxglove_client(tmp_path: Path) -> None:
    cfg = load_config("exp2_set1")
    cfg = dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=4.0))
    view = LiveView("127.0.0.1", 0)
    client = _Client(view.url)
    client.start()
    path = tmp_path / "live.mcap"
    try:
        run_realtime(cfg, seed=1, recording=path, status=False, live=view)
    finally:
        client.stop.set()
        client.join(timeout=10)
        view.close()
    assert client.error is None, client.error
    assert client.schemas == {"/estimate": ("foxglove.PoseInFrame", "protobuf"),
                              "/camera/image": ("foxglove.RawImage", "protobuf")}
    rec = read_recording(path)
    recorded = {e["sample_time_ns"]: e for e in rec.topics["rtp/observer/estimate"]}
    estimates = client.got["/estimate"]
    assert len(estimates) >= 5
    for e in estimates:  # each is one of the run's estimates, in the camera frame, as the workstation made it
        assert e["frame_id"] == "camera" and e["log_time"] == e["t_ns"]
        assert e["position"] == pytest.approx(recorded[e["t_ns"]]["position"], abs=1e-12)
    frames = {f["sample_time_ns"]: f for f in rec.topics["rtp/camera/frame"]}
    for image in client.got["/camera/image"]:
        assert (image["width"], image["height"], image["step"], image["encoding"]) == (640, 480, 640, "mono8")
        assert image["frame_id"] == "camera" and image["data"] == frames[image["t_ns"]]["data"]
    live = rec.run["live"]
    assert live["url"] == view.url and live["sent"]["estimate"] >= 5 and live["sent"]["image"] >= 2
    assert live["sent"]["tf"] > 0


def test_live_is_refused_for_a_lockstep_run_and_for_a_bad_address(capsys) -> None:
    from rt_pipeline.cli import main

    assert main(["run", "exp1_set1", "--mode", "lockstep", "--live"]) == 2
    assert "--live serves a real-time run" in capsys.readouterr().err
    assert main(["run", "exp1_set1", "--live", "nowhere"]) == 2
    assert "--live 'nowhere': expected HOST:PORT" in capsys.readouterr().err
