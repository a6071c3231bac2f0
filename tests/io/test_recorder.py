"""The recorder: the writer process gives the same file content as the in-process writer, and a run that dies
leaves a readable recording of everything it handed over."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np

from rt_pipeline.io.recorder import FRAME_TOPIC, Recorder, RecorderProcess, read_recording
from rt_pipeline.wire.messages import CameraVelocity, FrameHeader, RobotState


def _messages(n: int) -> list[tuple[str, bytes, int]]:
    out = []
    rng = np.random.default_rng(3)
    for k in range(n):
        t = 1_000_000_000 + k * 1_000_000
        q = tuple(float(v) for v in rng.normal(size=6))
        out.append(("rtp/puma/state", RobotState(k, t, q, q, (0.1, 0.2, 0.3), (1.0, 0.0, 0.0, 0.0)).encode(), t))
        if k % 33 == 0:
            out.append(("rtp/puma/velocity", CameraVelocity(k, t, (0.01, 0.0, 0.0), (0.0, 0.0, 0.07)).encode(), t))
            img = rng.integers(0, 256, (12, 16), dtype=np.uint8)
            header = FrameHeader(k, t, 16, 12, 16, FrameHeader.GREY8, 5_000_000)
            out.append(("rtp/camera/frame", header.encode() + img.tobytes(), t))
    out.append(("rtp/puma/state", b"\x01\x02 not a message", 2_000_000_000))
    out.append(("rtp/launcher/control", b'{"command": "stop"}', 2_000_000_001))
    return out


def test_writer_process_writes_what_the_in_process_writer_writes(tmp_path):
    msgs = _messages(700)
    paths = tmp_path / "inline.mcap", tmp_path / "process.mcap"
    for cls, path in zip((Recorder, RecorderProcess), paths, strict=True):
        rec = cls(path, {"experiment": {"id": "x"}})
        for key, data, t in msgs:
            rec.add(key, data, t)
        rec.add_metadata("rtp.run", {"seed": 4})
        rec.close()
        assert rec.bad == 1
    a, b = (read_recording(p) for p in paths)
    assert a.complete and b.complete
    assert a.topics == b.topics and a.log_times == b.log_times
    assert b.run == {"seed": 4} and b.config == {"experiment": {"id": "x"}}
    assert len(b.topics["rtp/puma/state"]) == 701  # the undecodable one is kept too, as base64
    assert b.topics["rtp/puma/state"][-1]["type"] == "raw"
    first = RobotState(**{k: tuple(v) if isinstance(v, list) else v
                          for k, v in b.topics["rtp/puma/state"][0].items() if k != "type"})
    assert first.encode() == msgs[0][1]  # every field of the message, by name, in the record
    assert b.topics["rtp/launcher/control"] == [{"command": "stop"}]
    frames = list(b.frames())
    assert len(frames) == 22 and frames[0][1].shape == (12, 16)
    # the frames counted, not decoded: everything else as read in full, the metadata by the summary's index
    lean = read_recording(paths[1], skip=(FRAME_TOPIC,))
    assert lean.topics[FRAME_TOPIC] == [None] * 22 and lean.complete
    assert {k: v for k, v in lean.topics.items() if k != FRAME_TOPIC} == {
        k: v for k, v in b.topics.items() if k != FRAME_TOPIC}
    assert lean.metadata == b.metadata and lean.run == {"seed": 4}


_DYING_RUN = textwrap.dedent("""
    import os, signal, sys
    from rt_pipeline.io.recorder import RecorderProcess
    from rt_pipeline.wire.messages import RobotState
    rec = RecorderProcess(sys.argv[1], {"experiment": {"id": "dies"}}, batch=64)
    for k in range(500):
        t = 1_000_000_000 + k * 1_000_000
        msg = RobotState(k, t, (0.0,) * 6, (0.0,) * 6, (0.0,) * 3, (1.0, 0.0, 0.0, 0.0))
        rec.add("rtp/puma/state", msg.encode(), t)
    rec.sync()
    print(rec._proc.pid, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
""")


def test_a_killed_run_leaves_every_handed_over_message_readable(tmp_path):
    path = tmp_path / "dies.mcap"
    proc = subprocess.run([sys.executable, "-c", _DYING_RUN, str(path)], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == -signal.SIGKILL
    writer_pid = int(proc.stdout.strip())
    try:  # the writer sees its input close and finishes the file on its own
        deadline = time.monotonic() + 30.0
        while not (path.exists() and read_recording(path).complete) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(writer_pid, signal.SIGKILL)
    rec = read_recording(path)
    assert rec.complete
    assert [m["seq"] for m in rec.topics["rtp/puma/state"]] == list(range(500))
    assert rec.config["experiment"]["id"] == "dies"


def test_a_file_cut_short_reads_every_message_before_the_cut(tmp_path):
    """A writer killed mid-run leaves a file with no summary and a cut chunk: what precedes the cut is read."""
    msgs = _messages(30_000)  # some 12 MB of JSON: three chunks
    path = tmp_path / "full.mcap"
    rec = Recorder(path, {"experiment": {"id": "cut"}})
    for key, data, t in msgs:
        rec.add(key, data, t)
    rec.close()
    full = read_recording(path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: int(path.stat().st_size * 0.7)])
    part = read_recording(cut)
    assert not part.complete
    assert part.config == {"experiment": {"id": "cut"}}  # the metadata precedes the messages
    states = part.topics["rtp/puma/state"]
    assert 0 < len(states) < len(full.topics["rtp/puma/state"])
    assert states == full.topics["rtp/puma/state"][: len(states)]
    assert part.log_times["rtp/puma/state"] == full.log_times["rtp/puma/state"][: len(states)]


def test_a_batch_of_robot_states_is_recorded_sample_by_sample_and_counted_so(tmp_path):
    singles = [(k, d, t) for k, d, t in _messages(100) if k == "rtp/puma/state" and d[:1] == b"\x01"][:100]
    batches = [b"".join(d for _, d, _ in singles[i:i + 10]) for i in range(0, 100, 10)]
    one_by_one, batched = tmp_path / "single.mcap", tmp_path / "batched.mcap"
    rec = RecorderProcess(one_by_one)
    for key, data, _ in singles:
        rec.add(key, data, 5)
    rec.close()
    rec = RecorderProcess(batched)
    for data in batches:
        rec.add("rtp/puma/state", data, 5)
    rec.add("rtp/puma/state", batches[0] + b"\x00", 6)  # not a whole batch: kept as one raw message
    rec.close()
    assert rec.counts["rtp/puma/state"] == 101 and rec.bad == 1
    a, b = read_recording(one_by_one), read_recording(batched)
    assert b.topics["rtp/puma/state"][:100] == a.topics["rtp/puma/state"]
    assert b.topics["rtp/puma/state"][100]["type"] == "raw"
