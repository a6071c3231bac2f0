"""Forged and stray messages on the bus and on the serial line of a real-time run, sent by plain zenoh sessions
and raw bytes on the pty written here from docs/WIRE.md and docs/SECURITY.md (struct, zlib, json, zenoh's own
config keys; no project codec).

On the open bus (``bus.security = "off"``): commands without the run's control key, a replayed genuine
heartbeat, a pose and a frame stamped an hour ahead, messages on a key of no process. Each is refused and
counted, and the run ends as a clean run of the same seed does.

On the secured bus (the default, ``"run"``): an outsider with no credentials is linked to nobody, one with a
made-up password is refused at the handshake, and a process holding the PUMA's own credentials may put only
the PUMA's keys (its forged commands, frames and poses are dropped at the router): nothing of it reaches a
process, and the run ends as the clean one does."""

from __future__ import annotations

import dataclasses
import json
import os
import random
import re
import struct
import threading
import time
import zlib
from pathlib import Path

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
# Real-time runs of one config and seed agree: the robots replay the control periods their loops missed
# (realtime.late_ticks), so three runs of this one gave the same RMS within 0.001 mm. A forgery that got through
# moved an axis by 0.2-1.2 m. A frame the host lost on the way (DROP congestion control), or one rendered or
# estimated without all its inputs, changes the run by that frame: then the looser bound.
SAME_SEED_M = 0.001
ONE_FRAME_LOST_M = 0.02
HOST_TIMING = re.compile(r"^(puma|two_link|camera) loop missed ")


def _robot_state(seq: int, t_ns: int, joints: int) -> bytes:
    """A RobotState (type 1) as WIRE.md gives it: n, q, qd, position, orientation (w, x, y, z)."""
    body = struct.pack("<B", joints) + struct.pack(f"<{2 * joints}d", *[0.0] * (2 * joints)) \
        + struct.pack("<3d", 5.0, 5.0, 5.0) + struct.pack("<4d", 1.0, 0.0, 0.0, 0.0)
    return HEADER.pack(1, 1, seq, t_ns) + body


def _frame(seq: int, t_ns: int, width: int = 640, height: int = 480) -> bytes:
    """A FrameHeader (type 4) and its grey pixels: width, height, stride, encoding 0, exposure."""
    return HEADER.pack(4, 1, seq, t_ns) + struct.pack("<HHIBI", width, height, width, 0, 1_000_000) \
        + bytes(width * height)


def _session_config(hub: str, mode: str = "peer", user: str = "", password: str = "") -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("connect/endpoints", json.dumps([hub]))
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]' if mode == "peer" else "[]")
    config.insert_json5("scouting/multicast/enabled", "false")
    if user:
        config.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    return config


class _Attacker(threading.Thread):
    """Joins the run's hub with a zenoh session of its own (loopback, no scouting; ``credentials`` gives it a
    client's user name and password, else it is an unauthenticated peer) and, 1 s after the launcher's start
    command, sends every forgery once; the genuine commands it saw are replayed as they were. Without anything
    seen (a secured bus gives it nothing) it waits the pre-roll out from the moment it joined."""

    def __init__(self, credentials=None) -> None:
        super().__init__(daemon=True)
        self.hub = ""
        self.credentials = credentials  # (user, password) or a callable of the run folder giving them
        self.seen: list[bytes] = []
        self.sent = threading.Event()

    def attach(self, bus, hub: str) -> None:
        self.hub = hub
        self.start()

    def run(self) -> None:
        user, password = self.credentials() if callable(self.credentials) else (self.credentials or ("", ""))
        config = _session_config(self.hub, "client" if user else "peer", user, password)
        with zenoh.open(config) as session:
            session.declare_subscriber("rtp/launcher/control", lambda s: self.seen.append(s.payload.to_bytes()))
            deadline = time.monotonic() + 12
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


def _cobs(data: bytes) -> bytes:
    """COBS as WIRE.md gives it: each group up to a 0x00 sent as its length + 1 and its bytes."""
    out = bytearray()
    for group in data.split(b"\x00"):
        out += bytes([len(group) + 1]) + group
    return bytes(out)


def _velocity_frame(seq: int, t_ns: int, v_c=(0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0)) -> bytes:
    """A serial velocity frame as WIRE.md gives it: 0x00 COBS(version, seq, t, v_c, omega, crc32) 0x00."""
    body = struct.pack("<BIq6d", 1, seq % 2**32, t_ns, *v_c, *omega)
    return b"\x00" + _cobs(body + struct.pack("<I", zlib.crc32(body))) + b"\x00"


class _LineAttacker(threading.Thread):
    """Writes on the PUMA's end of the run's serial line (RUN_DIR/serial_puma, the pty the launcher makes), 1 s
    into the measured run: a burst of line noise, one frame 2^30 sequence numbers ahead, one frame two numbers
    ahead stamped an hour ahead. It learns the genuine stream's sequence and clock from rtp/puma/velocity (the
    open bus)."""

    NOISE = 40

    def __init__(self, run_dir: Path) -> None:
        super().__init__(daemon=True)
        self.run_dir = run_dir
        self.hub = ""
        self.velocity: list[tuple[int, int]] = []  # (seq, sample_time_ns) seen on the bus
        self.sent = threading.Event()

    def attach(self, bus, hub: str) -> None:
        self.hub = hub
        self.start()

    def run(self) -> None:
        with zenoh.open(_session_config(self.hub)) as session:
            session.declare_subscriber("rtp/puma/velocity", lambda s: self.velocity.append(
                HEADER.unpack_from(s.payload.to_bytes())[2:]))
            deadline = time.monotonic() + 15
            while (len(self.velocity) < 30 * 4.0 or not os.path.exists(self.run_dir / "serial_puma")) \
                    and time.monotonic() < deadline:
                time.sleep(0.01)  # the pre-roll (3 s) and 1 s of the measured run
            seq, t_ns = self.velocity[-1]
            noise = bytes(random.Random(1).randrange(1, 256) for _ in range(self.NOISE))
            fd = os.open(self.run_dir / "serial_puma", os.O_WRONLY | os.O_NOCTTY)
            try:  # each a write of its own: a pty takes a small write whole, between the PUMA's frames
                os.write(fd, noise + b"\x00")
                os.write(fd, _velocity_frame(seq + 2**30, t_ns + 33_000_000, (0.3, 0.0, 0.0)))
                os.write(fd, _velocity_frame(seq + 2, t_ns + HOUR_NS, (0.0, 0.3, 0.0)))
            finally:
                os.close(fd)
        self.sent.set()


def _config(security: str):
    cfg = load_config("exp1_set4")
    return dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=6.0),
                               bus=dataclasses.replace(cfg.bus, security=security))


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """A run of the same seed on the open bus, nothing forged."""
    path = tmp_path_factory.mktemp("clean") / "clean.mcap"
    run_realtime(_config("off"), seed=1, recording=path, status=False)
    return analyse(read_recording(path, skip=(FRAME_TOPIC,))).summary()


def _same_run(attacked, clean: dict, lost_velocities: int = 0) -> None:
    summary = attacked.summary()
    for run in (summary, clean):  # a loaded host may miss loop periods (degraded): nothing else may be wrong
        assert run["verdict"] in ("ok", "degraded"), run["reasons"]
        assert all(HOST_TIMING.search(reason) for reason in run["reasons"]), run["reasons"]
    # 6 s at 30 Hz, + 1; frames go with zenoh's DROP congestion control (a late frame is worth nothing), so a
    # loaded host may lose one on the way
    assert clean["frames"]["received"] >= 180 and abs(summary["frames"]["received"] - clean["frames"]["received"]) <= 1
    sent, received = summary["velocity_messages"]["sent"], summary["velocity_messages"]["received"]
    assert received == sent - lost_velocities, (sent, received)  # every genuine sample but those refused
    exact = all(_every_frame(run) for run in (summary, clean))
    bound = SAME_SEED_M if exact else ONE_FRAME_LOST_M
    for axis in "xyz":
        assert abs(summary["rms_m"][axis] - clean["rms_m"][axis]) < bound, (axis, summary["rms_m"], clean["rms_m"])


def _every_frame(run: dict) -> bool:
    """Every frame due was rendered, arrived and was estimated with all its inputs."""
    camera = run["loops"].get("camera", {})
    return (camera.get("missed", 1) == 0 and run["frames"]["received"] == camera.get("periods")
            and not any(run["degraded_frames"].values()))


def test_forged_messages_on_the_bus_and_on_the_serial_line_are_refused_and_the_run_is_a_clean_one(tmp_path, clean):
    """Both attackers in one run: forged commands, a replayed heartbeat, a pose and a frame an hour ahead and
    stray keys on the open bus; line noise, a frame 2^30 ahead and one an hour ahead on the serial line."""
    attacked_path = tmp_path / "attacked.mcap"
    bus_attacker, line_attacker = _Attacker(), _LineAttacker(attacked_path.with_suffix(""))

    def attach(bus, hub: str) -> None:
        bus_attacker.attach(bus, hub)
        line_attacker.attach(bus, hub)

    run_realtime(_config("off"), seed=1, recording=attacked_path, status=False, on_bus=attach)
    assert bus_attacker.sent.wait(10) and line_attacker.sent.wait(10), "the attack was never sent"
    rec = read_recording(attacked_path, skip=(FRAME_TOPIC,))
    assert rec.run["security"] == "off"
    refused = rec.run["refused"]
    forged = len(FORGED_COMMANDS) + REPLAYS
    for process in ("puma", "two_link", "camera", "workstation"):
        assert refused["control"][process] == forged, refused
    assert refused["off_clock"]["camera poses"] == 1, refused
    assert refused["off_clock"]["workstation frames"] == 1, refused
    assert refused["keys"] == {"rtp/intruder/x": STRAY}
    assert "rtp/intruder/x" not in rec.topics
    attacked = analyse(rec)
    serial = attacked.serial
    # the noise, the seq 2^30 ahead, the frame an hour ahead of the stream's own clock: each dropped and counted,
    # none of them taking the sequence from the genuine frames
    assert serial["framing_errors"] >= 1 and serial["sequence_jumps"] == 1 and serial["time_jumps"] == 1, serial
    assert serial["reordered"] == serial["duplicates"] == serial["resyncs"] == 0, serial
    text = report_text(attacked)
    assert "refused, never used" in text and "time jumps" in text
    received = [r["v_c"] for r in rec.topics["rtp/workstation/velocity"]]
    assert (0.3, 0.0, 0.0) not in map(tuple, received) and (0.0, 0.3, 0.0) not in map(tuple, received)
    _same_run(attacked, clean)


def test_a_secured_run_admits_only_its_roles_and_each_only_to_its_own_keys(tmp_path, clean):
    """Three outsiders at once: no credentials (an open peer), a made-up password, and the PUMA's own user and
    password read from the run's folder (a compromised device). Only the last joins; none of its forgeries
    outside rtp/puma/** gets past the router. What it may put, a PUMA pose an hour ahead, the camera refuses
    by its time window."""
    attacked_path = tmp_path / "secured.mcap"
    folder = attacked_path.with_suffix("") / "security"

    def credentials(role: str) -> tuple[str, str]:  # from the role's zenoh file, as SECURITY.md describes it
        text = (folder / f"{role}.json5").read_text()
        auth = json.loads("\n".join(line for line in text.splitlines() if not line.startswith("//")))
        return auth["transport"]["auth"]["usrpwd"]["user"], auth["transport"]["auth"]["usrpwd"]["password"]

    outsider, insider = _Attacker(), _Attacker(lambda: credentials("puma"))
    refused_at_handshake: list[str] = []
    watched: list[bytes] = []  # a monitor with the launcher's role: it may watch the whole run
    monitor = []

    def attach(bus, hub: str) -> None:
        try:
            zenoh.open(_session_config(hub, "client", "puma", "guessed")).close()
        except zenoh.ZError as exc:
            refused_at_handshake.append(str(exc))
        monitor.append(zenoh.open(_session_config(hub, "client", *credentials("launcher"))))
        monitor[0].declare_subscriber("rtp/observer/estimate", lambda s: watched.append(s.payload.to_bytes()))
        outsider.attach(bus, hub)
        insider.attach(bus, hub)

    try:
        run_realtime(_config("run"), seed=1, recording=attacked_path, status=False, on_bus=attach)
    finally:
        for session in monitor:
            session.close()
    assert outsider.sent.wait(10) and insider.sent.wait(10), "the attack was never sent"
    assert len(refused_at_handshake) == 1, "a made-up password joined the secured bus"
    # its subscriber sees its own puts (zenoh delivers those locally), and nothing of the launcher's
    assert not any(b'"mac"' in p for p in outsider.seen), "an unauthenticated peer received the launcher's commands"
    assert any(b'"mac"' in p for p in insider.seen)  # the PUMA's role may hear the launcher's commands
    rec = read_recording(attacked_path, skip=(FRAME_TOPIC,))
    assert rec.run["security"] == "run"
    recorded = len(rec.topics["rtp/observer/estimate"])
    # the monitor saw the run: every estimate but perhaps the last, in flight when the router closed with the run
    assert recorded >= 170 and len(watched) >= recorded - 1, (len(watched), recorded)
    refused = rec.run["refused"]
    # no forged command reached a process, no frame nor stray key got past the router: nothing to refuse
    assert refused == {"off_clock": {"camera poses": 1}}, refused
    _same_run(analyse(rec), clean)
