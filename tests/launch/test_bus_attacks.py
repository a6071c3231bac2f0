"""Forged and stray messages on the open bus of a real-time run, sent by a plain zenoh session written here
from docs/WIRE.md (struct, json, no project codec): commands without the run's control key, a replayed genuine
heartbeat, a pose and a frame stamped an hour ahead, messages on a key of no process. Each is refused and
counted, and the run ends as a clean run of the same seed does."""

from __future__ import annotations

import dataclasses
import json
import struct
import threading
import time

import pytest
import zenoh

from rt_pipeline.experiment.config import load_config
from rt_pipeline.io.recorder import FRAME_TOPIC, read_recording
from rt_pipeline.launch.realtime import run_realtime
from rt_pipeline.study.analysis import analyse, report_text

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

HOUR_NS = 3600 * 10**9
HEADER = struct.Struct("<BBIq")  # type, version, seq, sample_time_ns (WIRE.md, Bus messages)
FORGED_COMMANDS = [{"command": "stop"}, {"command": "start", "t0_ns": 0}, {"command": "heartbeat"}]
REPLAYS = 3
STRAY = 5


def _robot_state(seq: int, t_ns: int, joints: int) -> bytes:
    """A RobotState (type 1) as WIRE.md gives it: n, q, qd, position, orientation (w, x, y, z)."""
    body = struct.pack("<B", joints) + struct.pack(f"<{2 * joints}d", *[0.0] * (2 * joints)) \
        + struct.pack("<3d", 5.0, 5.0, 5.0) + struct.pack("<4d", 1.0, 0.0, 0.0, 0.0)
    return HEADER.pack(1, 1, seq, t_ns) + body


def _frame(seq: int, t_ns: int, width: int = 640, height: int = 480) -> bytes:
    """A FrameHeader (type 4) and its grey pixels: width, height, stride, encoding 0, exposure."""
    return HEADER.pack(4, 1, seq, t_ns) + struct.pack("<HHIBI", width, height, width, 0, 1_000_000) \
        + bytes(width * height)


class _Attacker(threading.Thread):
    """Joins the run's hub with a zenoh session of its own (loopback, no scouting) and, 1 s after the launcher's
    start command, sends every forgery once; the genuine commands it saw are replayed as they were."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.hub = ""
        self.ready = threading.Event()
        self.seen: list[bytes] = []
        self.sent = threading.Event()

    def attach(self, _bus, hub: str) -> None:
        self.hub = hub
        self.ready.set()
        self.start()

    def run(self) -> None:
        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        config.insert_json5("connect/endpoints", json.dumps([self.hub]))
        config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
        config.insert_json5("scouting/multicast/enabled", "false")
        with zenoh.open(config) as session:
            session.declare_subscriber("rtp/launcher/control", lambda s: self.seen.append(s.payload.to_bytes()))
            deadline = time.monotonic() + 90
            while not any(b'"start"' in p for p in self.seen) and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(4.5)  # the robots' pre-roll and 1 s of the measured run
            for command in FORGED_COMMANDS:
                session.put("rtp/launcher/control", json.dumps(command))
            genuine = [p for p in self.seen if b'"heartbeat"' in p][-1:]
            for payload in genuine * REPLAYS:
                session.put("rtp/launcher/control", payload)
            now = time.monotonic_ns()
            session.put("rtp/camera/frame", _frame(10**6, now + HOUR_NS),
                        congestion_control=zenoh.CongestionControl.BLOCK)  # 300 kB: never dropped on the way
            session.put("rtp/puma/truth", _robot_state(10**6, now + HOUR_NS, 6))
            for k in range(STRAY):
                session.put("rtp/intruder/x", f"stray {k}")
            time.sleep(1.0)  # what was put leaves before the session closes
        self.sent.set()


def _config():
    cfg = load_config("exp1_set4")
    return dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=6.0))


def test_forged_commands_poses_frames_and_stray_keys_are_refused_and_the_run_is_a_clean_one(tmp_path):
    clean_path, attacked_path = tmp_path / "clean.mcap", tmp_path / "attacked.mcap"
    run_realtime(_config(), seed=1, recording=clean_path, status=False)
    attacker = _Attacker()
    run_realtime(_config(), seed=1, recording=attacked_path, status=False, on_bus=attacker.attach)
    assert attacker.sent.wait(10), "the attack was never sent"
    rec = read_recording(attacked_path, skip=(FRAME_TOPIC,))
    refused = rec.run["refused"]
    forged = len(FORGED_COMMANDS) + REPLAYS
    for process in ("puma", "two_link", "camera", "workstation"):
        assert refused["control"][process] == forged, refused
    assert refused["off_clock"]["camera poses"] == 1, refused
    assert refused["off_clock"]["workstation frames"] == 1, refused
    assert refused["keys"] == {"rtp/intruder/x": STRAY}
    assert "rtp/intruder/x" not in rec.topics
    attacked = analyse(rec)
    assert "refused, never used" in report_text(attacked)
    clean = analyse(read_recording(clean_path, skip=(FRAME_TOPIC,))).summary()
    summary = attacked.summary()
    assert summary["verdict"] == clean["verdict"] == "ok", (summary["reasons"], clean["reasons"])
    assert summary["frames"]["received"] == clean["frames"]["received"] == 181  # 6 s at 30 Hz, + 1
    for axis in "xyz":  # the same run: two real-time runs of one seed differ only by the host's timing
        assert abs(summary["rms_m"][axis] - clean["rms_m"][axis]) < 0.001, (axis, summary["rms_m"], clean["rms_m"])
