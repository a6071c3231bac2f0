"""Recording every stream of a run into one MCAP file, and reading it back.

Each bus key is an MCAP channel (topic = key expression). Messages are stored as JSON (``message_encoding``
"json" with a JSON Schema per message type), so the mcap library and Foxglove both read them without any of
this project's code. Camera frames are ``sensor_msgs/msg/Image`` in CDR (``ros2msg`` schema, mono8), which
Foxglove's image panel and ROS 2 tools read, so a replay sees exactly the pixels the workstation saw; after the
standard fields come two of ours, the frame's ``seq`` and ``exposure_ns``, which a reader of the standard
definition does not reach. The JSON chunks are zstd compressed, the frames' stored (``mcap_writer``). A
message's log time is when the recorder got it, its publish time the sender's sample time. The resolved config
and the run's facts are MCAP metadata records ("rtp.config", "rtp.run"). Writing is append-only and the
summary is written on ``close``; a run that dies leaves a file whose messages up to the fault
``read_recording`` still reads (the library's non-seeking reader).

``RecorderProcess`` has the same interface and does the decoding, JSON and writing in a process of its own
(fed in batches through a pipe), so a run's loop only appends to a list: on two cores it runs beside the run.
The writer writes its open chunks and flushes the file at least every ``FLUSH_INTERVAL_S`` and after every
metadata record, so a crash of either process, or a full disk, loses at most the last second. If the run's
process dies, the writer sees the pipe close and finishes the file. A write error (ENOSPC, EIO) ends the writer
with one line on its stderr and exit status ``WRITE_FAILED``; the run's process learns it from ``failure``.
The writer ignores SIGINT: a Ctrl-C to the terminal's process group is the run's process to act on, and the
writer finishes the file when that process closes the pipe.
"""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import fcntl
import json
import pickle
import queue
import signal
import struct
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Collection, Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

import orjson
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Metadata
from mcap.stream_reader import StreamReader

from rt_pipeline.errors import RecordingError, WireError
from rt_pipeline.io.files import NotRegularFileError, open_regular
from rt_pipeline.io.foxglove import SCHEMAS, FoxgloveViews
from rt_pipeline.io.mcap_writer import MAGIC as MCAP_MAGIC
from rt_pipeline.io.mcap_writer import McapWriter
from rt_pipeline.wire.messages import (
    FrameHeader,
    RobotState,
    decode,
    robot_state_values,
    robot_states_in,
    robot_states_values,
    split_robot_states,
)

if TYPE_CHECKING:
    import numpy as np

#: the ros2msg definition of the frames' schema: sensor_msgs/msg/Image, then this project's two fields
IMAGE_SCHEMA_NAME = "sensor_msgs/msg/Image"
IMAGE_DEFINITION = """std_msgs/Header header
uint32 height
uint32 width
string encoding
uint8 is_bigendian
uint32 step
uint8[] data
uint32 seq
int64 exposure_ns
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
_CDR_LE = b"\x00\x01\x00\x00"  # encapsulation: plain CDR, little-endian; alignment counts from after it
_FRAME_ID = "camera"
_FIELDS: dict[type, tuple[str, ...]] = {}
_ROBOT_STATE_TYPE = bytes([RobotState.TYPE])
_SCHEMAS: dict[type, dict] = {}
#: the writer flushes what it holds (open chunks, the file's buffer) at least this often, in seconds
FLUSH_INTERVAL_S = 1.0
#: the writer's exit status after a write error (a full disk): the file is readable up to its last flush
WRITE_FAILED = 3


def _cdr_pad(buf: bytearray, alignment: int) -> None:
    buf += bytes(-(len(buf) - len(_CDR_LE)) % alignment)


def _cdr_string(buf: bytearray, text: str) -> None:
    raw = text.encode()
    _cdr_pad(buf, 4)
    buf += struct.pack("<I", len(raw) + 1) + raw + b"\x00"


def encode_image_cdr(header: FrameHeader, pixels: bytes | memoryview) -> bytearray:
    """A grey frame as the CDR bytes of ``IMAGE_DEFINITION`` (sensor_msgs/msg/Image, then seq and exposure)."""
    sec, nanosec = divmod(header.sample_time_ns, 1_000_000_000)
    buf = bytearray(_CDR_LE)
    buf += struct.pack("<iI", sec, nanosec)
    _cdr_string(buf, _FRAME_ID)
    _cdr_pad(buf, 4)
    buf += struct.pack("<II", header.height, header.width)
    _cdr_string(buf, "mono8")
    buf += b"\x00"  # is_bigendian
    _cdr_pad(buf, 4)
    buf += struct.pack("<II", header.stride, len(pixels))
    buf += pixels
    _cdr_pad(buf, 4)
    buf += struct.pack("<I", header.seq)
    _cdr_pad(buf, 8)
    buf += struct.pack("<q", header.exposure_ns)
    return buf


def decode_image_cdr(data: bytes) -> dict:
    """The record of a frame written by ``encode_image_cdr``: its fields by name, ``data`` the pixel bytes."""
    if data[:4] != _CDR_LE:
        raise ValueError(f"not little-endian plain CDR (encapsulation {bytes(data[:4]).hex()})")
    pos = 4

    def aligned(n: int) -> int:
        return pos + (-(pos - 4) % n)

    def string() -> str:
        nonlocal pos
        pos = aligned(4)
        (n,) = struct.unpack_from("<I", data, pos)
        text = bytes(data[pos + 4:pos + 3 + n]).decode()
        pos += 4 + n
        return text

    sec, nanosec = struct.unpack_from("<iI", data, pos)
    pos += 8
    frame_id = string()
    pos = aligned(4)
    height, width = struct.unpack_from("<II", data, pos)
    pos += 8
    encoding = string()
    pos += 1  # is_bigendian
    pos = aligned(4)
    step, size = struct.unpack_from("<II", data, pos)
    pos += 8
    pixels = bytes(data[pos:pos + size])
    if len(pixels) != size:
        raise ValueError(f"image data cut short: {len(pixels)} of {size} bytes")
    pos += size
    pos = aligned(4)
    (seq,) = struct.unpack_from("<I", data, pos)
    pos += 4
    pos = aligned(8)
    (exposure_ns,) = struct.unpack_from("<q", data, pos)
    return {"sample_time_ns": sec * 1_000_000_000 + nanosec, "frame_id": frame_id, "width": width,
            "height": height, "encoding": encoding, "step": step, "data": pixels, "seq": seq,
            "exposure_ns": exposure_ns}


def _schema_for(cls: type) -> dict:
    if cls in _SCHEMAS:
        return _SCHEMAS[cls]
    props = {}
    for f in dataclasses.fields(cls):
        props[f.name] = {"type": "integer"} if f.type in ("int",) else {}
    schema = _SCHEMAS[cls] = {"type": "object", "title": cls.__name__, "properties": props}
    return schema


def single_messages(data: bytes) -> Iterable[bytes]:
    """The messages of a payload: each RobotState of a batch, else the payload itself."""
    if data[:1] == _ROBOT_STATE_TYPE and robot_states_in(data) > 1:
        return split_robot_states(data)
    return (data,)


def robot_state_record(data: bytes) -> dict | None:
    """The record of an encoded RobotState (None for anything else), built without the message object."""
    if data[:1] != _ROBOT_STATE_TYPE:
        return None
    try:
        return _state_record(robot_state_values(data))
    except WireError:
        return None  # not a valid RobotState: recorded as what it is


def robot_state_records(data: bytes) -> list[dict] | None:
    """The records of a payload of RobotStates of one joint count (one, or a batch), None for any other payload
    (``single_messages`` then splits it, and each part is recorded as what it is)."""
    if data[:1] != _ROBOT_STATE_TYPE or (states := robot_states_values(data)) is None:
        return None
    return [_state_record(values) for values in states]


def _state_record(values: tuple) -> dict:
    seq, t, q, qd, position, orientation = values
    return {"seq": seq, "sample_time_ns": t, "q": q, "qd": qd, "position": position, "orientation": orientation,
            "type": "RobotState"}


def message_record(msg: Any) -> dict:
    """A decoded wire message as its record: every field, and its type's name."""
    cls = type(msg)
    names = _FIELDS.get(cls)
    if names is None:
        names = _FIELDS[cls] = tuple(f.name for f in dataclasses.fields(cls))
    record = {name: getattr(msg, name) for name in names}
    record["type"] = cls.__name__
    return record


def other_record(data: bytes) -> tuple[dict, bool]:
    """A payload that is no wire message as its record: the JSON object it is (True), or its bytes in base64
    (``{"type": "raw", "data": ...}``, False)."""
    try:
        record = json.loads(data)
        if isinstance(record, dict):
            return record, True
    except (ValueError, UnicodeDecodeError):
        pass
    return {"type": "raw", "data": base64.b64encode(data).decode()}, False


class Recorder:
    """Append messages (encoded wire bytes) to an MCAP file; ``close()`` writes the summary."""

    def __init__(self, path: str | Path, config: dict | None = None, run: dict | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("wb")
        self._writer = McapWriter(self._fh)
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._seq: dict[str, int] = defaultdict(int)
        self._views = FoxgloveViews()
        self.counts: dict[str, int] = defaultdict(int)
        self.bad = 0
        self.closed = False
        if config is not None:
            self._writer.add_metadata("rtp.config", {"json": json.dumps(config)})
        if run is not None:
            self._writer.add_metadata("rtp.run", {k: json.dumps(v) for k, v in run.items()})

    def _channel(self, key: str, schema_name: str, schema: dict) -> int:
        """The JSON channel of ``key`` (its first message's schema names it)."""
        channel = self._channels.get((key, "json"))
        if channel is None:
            if schema_name not in self._schemas:
                self._schemas[schema_name] = self._writer.register_schema(
                    schema_name, "jsonschema", json.dumps(schema).encode())
            channel = self._channels[key, "json"] = self._writer.register_channel(
                key, "json", self._schemas[schema_name])
        return channel

    def _image_channel(self, key: str) -> int:
        channel = self._channels.get((key, "cdr"))
        if channel is None:
            if IMAGE_SCHEMA_NAME not in self._schemas:
                self._schemas[IMAGE_SCHEMA_NAME] = self._writer.register_schema(
                    IMAGE_SCHEMA_NAME, "ros2msg", IMAGE_DEFINITION.encode())
            channel = self._channels[key, "cdr"] = self._writer.register_channel(
                key, "cdr", self._schemas[IMAGE_SCHEMA_NAME], compressed=False)
        return channel

    def add(self, key: str, data: bytes, log_time_ns: int) -> None:
        """Record one payload received at ``log_time_ns``: an encoded message, or a batch of RobotStates (each
        recorded as its own message); undecodable bytes are counted, not fatal."""
        if (states := robot_state_records(data)) is not None:  # most messages: without the message objects
            self._add_states(key, states, int(log_time_ns))
            return
        for message in single_messages(data):
            self._add_one(key, message, log_time_ns)

    def _add_states(self, key: str, states: list[dict], log_time_ns: int) -> None:
        channel = self._channels.get((key, "json")) or self._channel(key, "rtp.RobotState", _schema_for(RobotState))
        add, dumps, seq = self._writer.add_message, orjson.dumps, self._seq[key]
        for record in states:
            add(channel, log_time_ns, record["sample_time_ns"], seq, dumps(record))
            seq += 1
            self._add_view(key, record, log_time_ns)
        self._seq[key] = seq
        self.counts[key] += len(states)

    def _add_one(self, key: str, data: bytes, log_time_ns: int) -> None:
        if (record := robot_state_record(data)) is not None:  # a part of a batch of mixed joint counts
            self._add_states(key, [record], int(log_time_ns))
            return
        try:
            msg = decode(data)
        except WireError:
            self._add_other(key, data, log_time_ns)
            return
        if isinstance(msg, FrameHeader):
            pixels = memoryview(data)[FrameHeader.SIZE:]  # 300 kB a frame: each copy of it counts
            if len(pixels) != msg.stride * msg.height:
                self._add_other(key, data, log_time_ns)
                return
            channel, payload = self._image_channel(key), encode_image_cdr(msg, pixels)
        else:
            cls = type(msg)
            channel = self._channel(key, f"rtp.{cls.__name__}", _schema_for(cls))
            record = message_record(msg)
            payload = orjson.dumps(record)
            self._add_view(key, record, log_time_ns)
        self._writer.add_message(channel, int(log_time_ns), int(msg.sample_time_ns), self._seq[key], payload)
        self._seq[key] += 1
        self.counts[key] += 1

    def _add_view(self, key: str, record: dict, log_time_ns: int) -> None:
        """The record's Foxglove view (``io.foxglove``), if it has one: its own topic, not counted in ``counts``
        (what was taken)."""
        if (view := self._views.view(key, record)) is None:
            return
        topic, message = view
        channel = self._channel(topic, SCHEMAS[topic]["title"], SCHEMAS[topic])
        stamp = message["timestamp"]
        self._writer.add_message(channel, int(log_time_ns), stamp["sec"] * 1_000_000_000 + stamp["nsec"],
                                 self._seq[topic], orjson.dumps(message))
        self._seq[topic] += 1

    def _add_other(self, key: str, data: bytes, log_time_ns: int) -> None:
        """A payload that is not one of our wire messages: a JSON object (the launcher's commands) is stored as
        it is; anything else as base64 ("rtp.Raw") and counted in ``bad``. Nothing taken is left out."""
        record, is_json = other_record(data)
        if is_json:
            channel = self._channel(key, "rtp.Json", {"type": "object", "title": "rtp.Json"})
        else:
            self.bad += 1
            channel = self._channel(key, "rtp.Raw", {"type": "object", "title": "rtp.Raw", "properties": {
                "data": {"type": "string", "contentEncoding": "base64"}}})
        self._writer.add_message(channel, int(log_time_ns), int(log_time_ns), self._seq[key], orjson.dumps(record))
        self._seq[key] += 1
        self.counts[key] += 1

    def add_metadata(self, name: str, values: dict[str, Any]) -> None:
        """A metadata record, flushed to the file with every message before it (a later record of the same name
        replaces it for readers: a run's facts written at its start are completed at its end)."""
        self._writer.add_metadata(name, {k: json.dumps(v) for k, v in values.items()})
        self.flush()

    def flush(self) -> None:
        """Every message added so far to the file (open chunks written, the file's buffer flushed)."""
        self._writer.flush()

    def close(self) -> None:
        if not self.closed:
            self._writer.finish()
            self._fh.close()
            self.closed = True


class RecorderProcess:
    """``Recorder`` in a child process (``python -m rt_pipeline.io.recorder``): ``add`` appends to a batch, and
    full batches are pickled down the child's stdin in order by a sender thread. ``flush()`` hands over the
    pending batch; ``sync()`` also waits until it is in the pipe (what a crash of this process cannot lose).

    ``counts`` (per key) is kept here, as messages are handed over; ``bad`` (undecodable messages) is known once
    ``close()`` has returned. ``close`` waits for the writer to finish the file (the summary), up to ``timeout_s``.
    """

    def __init__(self, path: str | Path, config: dict | None = None, run: dict | None = None,
                 batch: int = 256, timeout_s: float = 120.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # its stderr is a pipe, read once it has ended: a log file on a full disk could not take its last line
        self._proc = subprocess.Popen([sys.executable, "-m", "rt_pipeline.io.recorder", str(self.path)],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self._last_words: str | None = None
        with contextlib.suppress(AttributeError, OSError):  # fewer, larger writes (Linux; best effort)
            fcntl.fcntl(self._proc.stdin.fileno(), fcntl.F_SETPIPE_SZ, 1 << 20)
        self._batch: list[tuple[str, bytes, int]] = []
        self._batch_size = batch
        self._timeout_s = timeout_s
        self.counts: dict[str, int] = defaultdict(int)
        self.bad = 0
        self.closed = False
        # a sender thread pickles and writes, so that add() never waits for the writer (os.write frees the GIL)
        self._queue: queue.Queue = queue.Queue(maxsize=4096)
        self._error: BaseException | None = None
        self._sender = threading.Thread(target=self._send_loop, name="recorder-sender", daemon=True)
        self._sender.start()
        self._send(("open", config, run))

    @property
    def pid(self) -> int:
        """The writer process's PID."""
        return self._proc.pid

    @property
    def failure(self) -> str:
        """"" while the writer takes what it is given; else one line: why it stopped (its exit status and the
        last line of its log, or the pipe's error). Cheap: for a run's loop to poll."""
        code = self._proc.poll()
        if code is None and self._error is None:
            return ""
        if code == 0 and self.closed:
            return ""
        if code is None:
            how = f"stopped taking messages ({self._error})"
        else:
            how = f"was killed by signal {-code}" if code < 0 else f"exited with status {code}"
        if code is not None and self._last_words is None:  # it has ended: its stderr reads to its end
            self._last_words = self._proc.stderr.read().decode(errors="replace")
        tail = (self._last_words or "").strip().splitlines()[-1:]
        return f"the recorder process {how}" + (f": {tail[0]}" if tail else "") + \
            f"; {self.path} holds what it had flushed"

    def _send(self, item: tuple) -> None:
        if self._error is not None:
            raise RuntimeError(f"{self.path}: the recorder process is gone ({self._error})")
        self._queue.put(item)

    def _send_loop(self) -> None:
        stdin = self._proc.stdin
        while True:
            item = self._queue.get()
            if item is None:  # the end, also after a broken pipe: closing flushes, which may fail again
                with contextlib.suppress(OSError, ValueError):
                    stdin.close()
                self._queue.task_done()
                return
            try:
                if self._error is None:
                    pickle.dump(item, stdin, protocol=pickle.HIGHEST_PROTOCOL)
                    stdin.flush()
            except (BrokenPipeError, OSError, ValueError) as exc:
                self._error = exc
            finally:
                self._queue.task_done()

    def sync(self) -> None:
        """Wait until everything handed over so far is in the writer's pipe."""
        self.flush()
        self._queue.join()

    def add(self, key: str, data: bytes, log_time_ns: int) -> None:
        """Hand over one payload; ``counts`` counts what the file will hold (each RobotState of a batch)."""
        self._batch.append((key, data, log_time_ns))
        self.counts[key] += (robot_states_in(data) or 1) if data[:1] == _ROBOT_STATE_TYPE else 1
        if len(self._batch) >= self._batch_size:
            self.flush()

    def flush(self) -> None:
        """Hand the pending batch to the writer now (it is sent anyway when full)."""
        if self._batch:
            self._send(("messages", self._batch))
            self._batch = []

    def add_metadata(self, name: str, values: dict[str, Any]) -> None:
        self.flush()
        self._send(("metadata", name, values))

    def close(self) -> None:
        """Hand over the rest, let the writer finish the file and wait for it (up to ``timeout_s``).
        ``RuntimeError`` when the writer had gone or failed: the file then holds what it had flushed."""
        if self.closed:
            return
        failure = self.failure
        self.closed = True
        try:
            if not failure:
                self.flush()
                self._queue.put(("close",))
            self._queue.put(None)  # the sender closes the pipe: the writer finishes on end of input
            self._sender.join(self._timeout_s)
            if self._sender.is_alive():  # blocked on a writer that takes nothing: end it, the pipe breaks
                self._proc.kill()
            if self._sender.is_alive() or self._error is not None or failure:
                raise RuntimeError(f"{self.path}: {failure or f'the recorder process is gone ({self._error})'}")
            out = self._proc.stdout.read()  # the writer's reply once the file is finished
            self._proc.wait(timeout=self._timeout_s)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            raise RuntimeError(f"{self.path}: the recorder did not finish within {self._timeout_s:g} s") from None
        if self._proc.returncode != 0:
            raise RuntimeError(f"{self.path}: the recorder process exited with status {self._proc.returncode}")
        with contextlib.suppress(ValueError):
            self.bad = int(json.loads(out or b"{}").get("bad", 0))


class MemoryRecorder:
    """What a ``Recorder`` writes, kept in memory as ``read_recording(path, skip=(FRAME_TOPIC,))`` reads it
    back: the same records (through the same JSON encoding, so a NaN is None and a tuple a list), frames as
    None, the same metadata. ``recording()`` gives the ``Recording``; a run's analysis from it equals the one
    from its file, without writing or reading 80 MB."""

    def __init__(self, path: str | Path, config: dict | None = None, run: dict | None = None) -> None:
        self.path = Path(path)
        self.topics: dict[str, list[dict | None]] = defaultdict(list)
        self.log_times: dict[str, list[int]] = defaultdict(list)
        self.metadata: dict[str, dict[str, Any]] = {}
        if config is not None:
            self.metadata["rtp.config"] = {"json": json.dumps(config)}
        if run is not None:
            self.add_metadata("rtp.run", run)

    def add(self, key: str, data: bytes, log_time_ns: int) -> None:
        """One payload, as ``Recorder.add`` takes it (a batch of RobotStates is one record each)."""
        if (states := robot_state_records(data)) is not None:  # finite numbers only: as JSON reads them back
            self.topics[key] += states
            self.log_times[key] += [int(log_time_ns)] * len(states)
            return
        for message in single_messages(data):
            self._add_one(key, message, log_time_ns)

    def _add_one(self, key: str, data: bytes, log_time_ns: int) -> None:
        self.log_times[key].append(int(log_time_ns))
        if (state := robot_state_record(data)) is not None:  # a part of a batch of mixed joint counts
            self.topics[key].append(state)
            return
        try:
            msg = decode(data)
        except WireError:
            record = other_record(data)[0]
        else:
            if isinstance(msg, FrameHeader):
                self.topics[key].append(None)
                return
            record = message_record(msg)
        self.topics[key].append(orjson.loads(orjson.dumps(record)))  # NaN as None, tuples as lists

    def add_metadata(self, name: str, values: dict[str, Any]) -> None:
        self.metadata[name] = {k: json.dumps(v) for k, v in values.items()}

    def recording(self) -> Recording:
        return Recording(self.path, dict(self.topics), dict(self.log_times), dict(self.metadata), True)


def _writer_main(path: str) -> int:
    """The child's loop: unpickle items from stdin until "close" or end of input (the parent died); flush at
    least every ``FLUSH_INTERVAL_S``; on a write error, one line on stderr and ``WRITE_FAILED``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    source = sys.stdin.buffer
    recorder: Recorder | None = None
    next_flush = time.monotonic() + FLUSH_INTERVAL_S
    try:
        while True:
            try:
                item = pickle.load(source)
            except EOFError:
                break
            kind = item[0]
            if kind == "open":
                recorder = Recorder(path, item[1], item[2])
                recorder.flush()
            elif recorder is None:
                raise RuntimeError("the first item must be 'open'")
            elif kind == "messages":
                add = recorder.add
                for key, data, t in item[1]:
                    add(key, data, t)
            elif kind == "metadata":
                recorder.add_metadata(item[1], item[2])
            elif kind == "close":
                break
            if recorder is not None and time.monotonic() >= next_flush:
                recorder.flush()
                next_flush = time.monotonic() + FLUSH_INTERVAL_S
        if recorder is not None:
            recorder.close()
    except OSError as exc:  # a full disk, an I/O error: what was flushed stays readable
        with contextlib.suppress(OSError):
            print(f"cannot write {path}: {exc.strerror or exc}", file=sys.stderr, flush=True)
        return WRITE_FAILED
    except BaseException:
        if recorder is not None:
            with contextlib.suppress(OSError):
                recorder.close()
        raise
    with contextlib.suppress(BrokenPipeError):  # the run's process has gone: no one is left to tell
        sys.stdout.write(json.dumps({"bad": recorder.bad if recorder else 0}))
        sys.stdout.flush()
    return 0


@dataclasses.dataclass
class Recording:
    """A recording read back: messages per topic (JSON dicts, in order), metadata. ``truncated`` says in a few
    words why the file ends early ("" when it is whole, ``complete`` then True): its messages are those of the
    chunks before the cut, its metadata the records before it."""

    path: Path
    topics: dict[str, list[dict]]
    log_times: dict[str, list[int]]
    metadata: dict[str, dict[str, Any]]
    complete: bool
    truncated: str = ""

    @property
    def config(self) -> dict:
        """The resolved config the run recorded ("rtp.config") as plain data: a JSON object whose entries are
        tables (``source`` a string, ``thesis`` possibly null). ``RecordingError`` when it is missing or not
        that shape. Its values are not checked here: ``rt_pipeline.experiment.config.config_from_dict`` does."""
        entry = self.metadata.get("rtp.config")
        if entry is None:
            if self.truncated:
                raise RecordingError(f"{self.path}: no rtp.config metadata before the cut ({self.truncated})")
            raise RecordingError(f"{self.path}: no rtp.config metadata: not a recording made by rtp")
        text = entry.get("json")
        if not isinstance(text, str):
            raise RecordingError(f"{self.path}: rtp.config metadata has no 'json' entry")
        try:
            cfg = json.loads(text)
        except (ValueError, RecursionError) as exc:
            raise RecordingError(f"{self.path}: rtp.config is not valid JSON ({_first_line(exc)})") from None
        if not isinstance(cfg, dict):
            raise RecordingError(f"{self.path}: rtp.config is a JSON {type(cfg).__name__}, not an object of tables")
        bad = [k for k, v in cfg.items() if not (isinstance(v, dict) or v is None or k == "source")]
        if bad:
            raise RecordingError(f"{self.path}: rtp.config: {bad[0]!r} is not a table")
        return cfg

    @property
    def run(self) -> dict:
        """The run's facts ("rtp.run": mode, seed, counters ...); {} when the file has none (a cut one).
        ``RecordingError`` when a value is not JSON."""
        out = {}
        for key, value in self.metadata.get("rtp.run", {}).items():
            try:
                out[key] = json.loads(value)
            except (TypeError, ValueError, RecursionError) as exc:
                raise RecordingError(f"{self.path}: rtp.run {key!r} is not valid JSON ({_first_line(exc)})") from None
        return out

    def frames(self, topic: str = "rtp/camera/frame") -> Iterator[tuple[dict, np.ndarray]]:
        """(record, grey image) for each recorded frame (sensor_msgs/msg/Image, mono8)."""
        import numpy as np  # here: the writer process, which imports this module, does without numpy

        for rec in self.topics.get(topic, []):
            raw = np.frombuffer(rec["data"], np.uint8).reshape(rec["height"], rec["step"])
            yield rec, raw[:, : rec["width"]]


#: the topic that is most of a recording's bytes (lossless frames), for ``read_recording(skip=...)``
FRAME_TOPIC = "rtp/camera/frame"


def _first_line(exc: BaseException, limit: int = 120) -> str:
    text = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _open_recording(path: Path) -> BinaryIO:
    """The file opened for reading, or ``RecordingError``: it must be a regular file (``io.files.open_regular``:
    a FIFO, a device or a folder is refused before any read could wait or never end) that starts with the MCAP
    magic."""
    try:
        fh = open_regular(path)
    except NotRegularFileError as exc:
        raise RecordingError(f"{path}: {exc.kind}, not a recording (an MCAP file)") from None
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open: {exc.strerror}") from None
    try:
        head = fh.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            if not head:
                raise RecordingError(f"{path}: an empty file, not a recording (an MCAP file)")
            if MCAP_MAGIC.startswith(head):
                raise RecordingError(f"{path}: cut short within its first {len(MCAP_MAGIC)} bytes")
            raise RecordingError(f"{path}: not an MCAP file (it does not start with the MCAP magic)")
        fh.seek(0)
    except OSError as exc:
        fh.close()
        raise RecordingError(f"{path}: cannot read: {exc.strerror}") from None
    except BaseException:
        fh.close()
        raise
    return fh


def _cut_reason(exc: Exception, messages: int) -> str:
    if isinstance(exc, EndOfFile | struct.error):
        return f"cut short after {messages} messages: the file ends inside a record"
    return f"cut short after {messages} messages: {_first_line(exc, 80)}"


def merge_recordings(run: Recording, *hosts: Recording) -> Recording:
    """One run's recordings as one: ``run``, the run's host's (its config, facts and every topic it has), with
    each topic that only a host's own log holds (a remote device's 1 kHz state, ``rtp node``) taken from there.
    A topic both hold is the run's, so nothing is counted twice."""
    topics, log_times = dict(run.topics), dict(run.log_times)
    for host in hosts:
        for topic, messages in host.topics.items():
            if topic not in topics:
                topics[topic], log_times[topic] = messages, host.log_times.get(topic, [])
    truncated = "; ".join(r.truncated for r in (run, *hosts) if r.truncated)
    return dataclasses.replace(run, topics=topics, log_times=log_times,
                               complete=all(r.complete for r in (run, *hosts)), truncated=truncated)


def read_recording(path: str | Path, skip: Collection[str] = ()) -> Recording:
    """Every message of an MCAP file written by ``Recorder``, also of one cut short by a crash (``truncated`` then
    says so, and the messages are those of the chunks before the cut). The topics in ``skip`` are counted, not
    decoded: their messages are None (``skip=(FRAME_TOPIC,)`` reads a 60 s run's books and estimates in a
    fraction of the time; the frames are 95 % of the file).

    ``RecordingError`` (one line naming the file) for a path that is missing, not a regular file (a FIFO, a
    device, a folder: refused without reading) or not an MCAP file; ``Recording.config`` raises it for a file
    without a usable "rtp.config" (an MCAP not made by rtp, or one cut short before it). The config's values are
    not checked here (``rt_pipeline.experiment.config.config_from_dict`` does)."""
    path = Path(path)
    topics: dict[str, list[dict]] = defaultdict(list)
    log_times: dict[str, list[int]] = defaultdict(list)
    metadata: dict[str, dict[str, Any]] = {}
    truncated = ""
    with _open_recording(path) as fh:
        reader = NonSeekingReader(fh, validate_crcs=True)
        count = 0
        try:
            # in file order: the library's default (log-time order) sorts the whole file first, and a file cut
            # short would then give nothing at all; a channel's messages are in the file as they were added
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                if channel.topic in skip:
                    record = None
                elif channel.message_encoding == "cdr":
                    record = decode_image_cdr(message.data)
                else:
                    record = orjson.loads(message.data)
                topics[channel.topic].append(record)
                log_times[channel.topic].append(message.log_time)
                count += 1
        except Exception as exc:  # a truncated file (a crashed run) ends where its data ends
            truncated = _cut_reason(exc, count)
        metadata = {} if truncated else _indexed_metadata(fh)
        if not metadata:  # no summary to seek by (a cut file): read the records from the start
            fh.seek(0)
            try:
                for record in _metadata_records(fh):
                    metadata[record.name] = dict(record.metadata)
            except Exception as exc:  # the same: metadata up to the cut
                truncated = truncated or _cut_reason(exc, count)
    return Recording(path, dict(topics), dict(log_times), metadata, not truncated, truncated)


def _indexed_metadata(fh: BinaryIO) -> dict[str, dict[str, Any]]:
    """The metadata of a complete file through its summary's index (a seek, not a second pass over the data)."""
    try:
        fh.seek(0)
        return {m.name: dict(m.metadata) for m in SeekingReader(fh).iter_metadata()}
    except Exception:
        return {}


def _metadata_records(fh) -> Iterator[Any]:
    for record in StreamReader(fh, skip_magic=False).records:
        if isinstance(record, Metadata):
            yield record


if __name__ == "__main__":
    sys.exit(_writer_main(sys.argv[1]))
