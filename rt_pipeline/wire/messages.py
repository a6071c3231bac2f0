"""Message types of the bus and their compact binary encodings (docs/WIRE.md). Pure: no I/O, no clock.

Every message starts with the same 14-byte header, little-endian::

    type:u8 | version:u8 | seq:u32 | sample_time_ns:i64

``sample_time_ns`` is the sender's monotonic clock (ns) at the moment the data describes (the encoder sample, the
frame's exposure mid-time), so latency can be traced across processes on one machine. ``decode(bytes)`` returns
the right message type from the header; a wrong type, version or length raises ``WireError``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar

from rt_pipeline.errors import WireError

VERSION = 1
_HEADER = struct.Struct("<BBIq")
#: sequence numbers are u32 on the wire and wrap: a 1 kHz stream passes 2^32 after 49.7 days
SEQ_MASK = 0xFFFF_FFFF


Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class RobotState:
    """A robot's measured joints and the pose of its tool or end effector (1 kHz, ``rtp/<robot>/state``).

    q (rad), qd (rad/s) for n joints; position (m) and orientation quaternion (w, x, y, z) of the tool frame
    (PUMA: the camera) or end effector (two-link: the target) in the world frame F.
    """

    TYPE: ClassVar[int] = 1
    seq: int
    sample_time_ns: int
    q: tuple[float, ...]
    qd: tuple[float, ...]
    position: Vec3
    orientation: tuple[float, float, float, float]

    def encode(self) -> bytes:
        return encode_robot_state(self.seq, self.sample_time_ns, self.q, self.qd, self.position, self.orientation)

    @classmethod
    def _decode(cls, seq: int, t: int, body: bytes) -> RobotState:
        if not body:
            raise WireError("RobotState without a joint count")
        n = body[0]
        if n > 16:
            raise WireError(f"RobotState with {n} joints (at most 16)")
        return cls(seq, t, *_state_fields(n, _unpack(_ROBOT_STATE_BODY[n], body)[1:]))


#: RobotState's whole message and its body (joint count, then the doubles) for each joint count, compiled once:
#: two robots publish two of them every millisecond
_ROBOT_STATE = tuple(struct.Struct(f"<BBIqB{2 * n + 7}d") for n in range(17))
_ROBOT_STATE_BODY = tuple(struct.Struct(f"<B{2 * n + 7}d") for n in range(17))


def _state_fields(n: int, f: tuple[float, ...]) -> tuple[tuple[float, ...], tuple[float, ...], Vec3,
                                                         tuple[float, float, float, float]]:
    """(q, qd, position, orientation) from a RobotState's doubles, n joints."""
    return f[:n], f[n:2 * n], f[2 * n:2 * n + 3], f[2 * n + 3:]  # type: ignore[return-value]


def encode_robot_state(seq: int, sample_time_ns: int, q: tuple[float, ...], qd: tuple[float, ...],
                       position: Vec3, orientation: tuple[float, float, float, float]) -> bytes:
    """``RobotState(...).encode()`` without building the message object (the robots' 1 kHz streams)."""
    n = len(q)
    if len(qd) != n or n > 16:
        raise WireError(f"q and qd must have the same length (<= 16), got {len(q)} and {len(qd)}")
    return _ROBOT_STATE[n].pack(RobotState.TYPE, VERSION, seq & SEQ_MASK, sample_time_ns, n, *q, *qd, *position,
                                *orientation)


@dataclass(frozen=True, slots=True)
class CameraVelocity:
    """The camera twist u = [v_c (m/s), omega (rad/s)], the camera's velocity relative to the world in the camera
    frame (Eq. 2-3), at ``sample_time_ns`` (the encoder sample it was computed from): what the PUMA's PC sends at
    30 Hz over the serial link (``velocity_frame``) and on ``rtp/puma/velocity``, and what the workstation
    re-publishes as received on ``rtp/workstation/velocity``."""

    TYPE: ClassVar[int] = 2
    _BODY: ClassVar[struct.Struct] = struct.Struct("<6d")
    seq: int
    sample_time_ns: int
    v_c: Vec3
    omega: Vec3

    def encode(self) -> bytes:
        return _HEADER.pack(self.TYPE, VERSION, self.seq & SEQ_MASK, self.sample_time_ns) + self._BODY.pack(
            *self.v_c, *self.omega)

    @classmethod
    def _decode(cls, seq: int, t: int, body: bytes) -> CameraVelocity:
        v = _unpack(cls._BODY, body)
        return cls(seq, t, v[:3], v[3:])


@dataclass(frozen=True, slots=True)
class FrameHeader:
    """A camera frame's header; the raw pixels follow it in the same payload (``rtp/camera/frame``).

    sample_time_ns is the exposure mid-time; encoding 0 = 8-bit grey, row-major, ``stride`` bytes per row.
    """

    TYPE: ClassVar[int] = 4
    _BODY: ClassVar[struct.Struct] = struct.Struct("<HHIBI")
    GREY8: ClassVar[int] = 0
    seq: int
    sample_time_ns: int
    width: int
    height: int
    stride: int
    encoding: int
    exposure_ns: int

    SIZE: ClassVar[int] = _HEADER.size + 13

    def encode(self) -> bytes:
        return _HEADER.pack(self.TYPE, VERSION, self.seq & SEQ_MASK, self.sample_time_ns) + self._BODY.pack(
            self.width, self.height, self.stride, self.encoding, self.exposure_ns)

    @classmethod
    def _decode(cls, seq: int, t: int, body: bytes) -> FrameHeader:
        w, h, stride, enc, exposure = _unpack(cls._BODY, body[: cls._BODY.size])
        return cls(seq, t, w, h, stride, enc, exposure)


@dataclass(frozen=True, slots=True)
class Estimate:
    """The observer's estimate at a frame's exposure time (``rtp/observer/estimate``).

    x_hat = [X/Z, Y/Z, 1/Z]; position = [X, Y, Z] (m, camera frame); pixel (u, v) of the track; status: the
    observer's status code; flags: bit 0 velocity stale, bit 1 no measurement, bit 2 depth clamped, bit 3 held
(the estimate is the last one, frozen while the velocities are stale), bit 4 restarted (the estimator started
again from its held depth);
    velocities_used: how many velocity samples the workstation had taken in when it processed this frame (so a
    replay feeds the observer exactly what it had). received_ns, tracked_ns, published_ns: the workstation's
    clock when the frame arrived, when its track was done and when this estimate was published (latency tracing;
    0 when unknown).
    """

    TYPE: ClassVar[int] = 5
    _BODY: ClassVar[struct.Struct] = struct.Struct("<8dbHIqqq")
    FLAG_VELOCITY_STALE: ClassVar[int] = 1
    FLAG_NO_MEASUREMENT: ClassVar[int] = 2
    FLAG_DEPTH_CLAMPED: ClassVar[int] = 4
    FLAG_HELD: ClassVar[int] = 8
    FLAG_RESTARTED: ClassVar[int] = 16
    seq: int
    sample_time_ns: int
    x_hat: Vec3
    position: Vec3
    pixel: tuple[float, float]
    status: int
    flags: int
    velocities_used: int = 0
    received_ns: int = 0
    tracked_ns: int = 0
    published_ns: int = 0

    def encode(self) -> bytes:
        return _HEADER.pack(self.TYPE, VERSION, self.seq & SEQ_MASK, self.sample_time_ns) + self._BODY.pack(
            *self.x_hat, *self.position, *self.pixel, self.status, self.flags, self.velocities_used,
            self.received_ns, self.tracked_ns, self.published_ns)

    @classmethod
    def _decode(cls, seq: int, t: int, body: bytes) -> Estimate:
        v = _unpack(cls._BODY, body)
        return cls(seq, t, v[:3], v[3:6], v[6:8], v[8], v[9], v[10], v[11], v[12], v[13])


class ProcessState(IntEnum):
    """A process's state in a real-time run (``Health.state``)."""

    STARTING = 0
    READY = 1  # built and on the bus, waiting for the launcher's start command
    RUNNING = 2
    STOPPING = 3  # its loop has ended
    FAILED = 4
    HELD = 5  # a robot that heard no launcher heartbeat: its arm brought to rest and held


@dataclass(frozen=True, slots=True, kw_only=True)
class Health:
    """A process's state and loop health (``rtp/<process>/health``, 10 Hz while it runs).

    ticks, missed, overruns: the periodic loop's counts (0 for a process without one); lateness is wake-up time
    minus deadline, compute the work of a tick, both in microseconds.
    """

    TYPE: ClassVar[int] = 6
    _BODY: ClassVar[struct.Struct] = struct.Struct("<BQQQ6f")
    seq: int
    sample_time_ns: int
    state: ProcessState
    ticks: int = 0
    missed: int = 0
    overruns: int = 0
    lateness_p50_us: float = 0.0
    lateness_p99_us: float = 0.0
    lateness_max_us: float = 0.0
    compute_p50_us: float = 0.0
    compute_p99_us: float = 0.0
    compute_max_us: float = 0.0

    def encode(self) -> bytes:
        return _HEADER.pack(self.TYPE, VERSION, self.seq & SEQ_MASK, self.sample_time_ns) + self._BODY.pack(
            self.state, self.ticks, self.missed, self.overruns, self.lateness_p50_us, self.lateness_p99_us,
            self.lateness_max_us, self.compute_p50_us, self.compute_p99_us, self.compute_max_us)

    @classmethod
    def _decode(cls, seq: int, t: int, body: bytes) -> Health:
        state, ticks, missed, overruns, *times = _unpack(cls._BODY, body)
        try:
            state = ProcessState(state)
        except ValueError:
            raise WireError(f"Health with unknown state {state}") from None
        return cls(seq=seq, sample_time_ns=t, state=state, ticks=ticks, missed=missed, overruns=overruns,
                   lateness_p50_us=times[0], lateness_p99_us=times[1], lateness_max_us=times[2],
                   compute_p50_us=times[3], compute_p99_us=times[4], compute_max_us=times[5])


@dataclass(frozen=True, slots=True, kw_only=True)
class WorkstationStatus:
    """The workstation's books (``rtp/workstation/status``, 10 Hz beside its health): frames received, tracked
    and lost, estimates published, velocity samples taken in, frames whose velocity source was stale, frames
    held, restarts of the estimator, and updates the estimator refused."""

    TYPE: ClassVar[int] = 7
    _BODY: ClassVar[struct.Struct] = struct.Struct("<9I")
    seq: int
    sample_time_ns: int
    frames: int = 0
    tracked: int = 0
    lost: int = 0
    estimates: int = 0
    velocities: int = 0
    stale_frames: int = 0
    held_frames: int = 0
    restarts: int = 0
    observer_errors: int = 0

    def encode(self) -> bytes:
        return _HEADER.pack(self.TYPE, VERSION, self.seq & SEQ_MASK, self.sample_time_ns) + self._BODY.pack(
            self.frames, self.tracked, self.lost, self.estimates, self.velocities, self.stale_frames,
            self.held_frames, self.restarts, self.observer_errors)

    @classmethod
    def _decode(cls, seq: int, t: int, body: bytes) -> WorkstationStatus:
        v = _unpack(cls._BODY, body)
        return cls(seq=seq, sample_time_ns=t, frames=v[0], tracked=v[1], lost=v[2], estimates=v[3],
                   velocities=v[4], stale_frames=v[5], held_frames=v[6], restarts=v[7], observer_errors=v[8])


MESSAGE_TYPES = {cls.TYPE: cls for cls in (RobotState, CameraVelocity, FrameHeader, Estimate, Health,
                                           WorkstationStatus)}
Message = RobotState | CameraVelocity | FrameHeader | Estimate | Health | WorkstationStatus


def _unpack(fmt: str | struct.Struct, body: bytes) -> tuple:
    s = fmt if isinstance(fmt, struct.Struct) else struct.Struct(fmt)
    if len(body) != s.size:
        raise WireError(f"body of {len(body)} bytes, expected {s.size}")
    return s.unpack(body)


def peek_header(data: bytes) -> tuple[int, int, int]:
    """(type, seq, sample_time_ns) of an encoded message without decoding its body."""
    if len(data) < _HEADER.size:
        raise WireError(f"{len(data)} bytes is shorter than the {_HEADER.size}-byte header")
    kind, version, seq, t = _HEADER.unpack_from(data)
    if version != VERSION:
        raise WireError(f"wire version {version}, expected {VERSION}")
    return kind, seq, t


#: a device's message stamped further than this (s) from its receiver's clock is dropped and counted
#: (``bus.sample_window_s``): one stamped an hour ahead must not freeze what is rendered or estimated
DEFAULT_SAMPLE_WINDOW_S = 1.0


def sample_time(data: bytes) -> int:
    """The sample time of a message already checked (``split_robot_states``, ``decode``): no check again."""
    return _HEADER.unpack_from(data)[3]


def robot_state_time(data: bytes) -> int:
    """The sample time of an encoded RobotState, checked (type, version, length) without decoding its values;
    ``WireError`` for anything else."""
    kind, _, t = peek_header(data)
    if kind != RobotState.TYPE:
        raise WireError(f"message type {kind}, expected a RobotState ({RobotState.TYPE})")
    if len(data) <= _HEADER.size or data[_HEADER.size] > 16 or len(data) != _ROBOT_STATE[data[_HEADER.size]].size:
        raise WireError(f"a RobotState of {len(data)} bytes does not match its joint count")
    return t


def _robot_state_ends(data: bytes) -> list[int] | None:
    """Where each RobotState of a payload of them back to back ends, each header checked (type, version, joint
    count, length); None unless the whole payload is RobotStates."""
    ends, offset, end = [], 0, len(data)
    while offset < end:
        if end - offset <= _HEADER.size or data[offset] != RobotState.TYPE or data[offset + 1] != VERSION \
                or data[offset + _HEADER.size] > 16:
            return None
        offset += _ROBOT_STATE[data[offset + _HEADER.size]].size
        ends.append(offset)
    return ends if ends and offset == end else None


def split_robot_states(data: bytes) -> list[bytes]:
    """The RobotState messages of one payload of a 1 kHz stream: a single message, or a batch of them back to
    back, oldest first (``bus.state_batch``; docs/WIRE.md), each checked as ``robot_state_time`` checks one;
    ``WireError`` unless the whole payload is RobotStates."""
    ends = _robot_state_ends(data)
    if ends is None:
        raise WireError(f"a payload of {len(data)} bytes that is not one or more whole RobotStates")
    return [data[a:b] for a, b in zip([0, *ends[:-1]], ends, strict=True)]


def robot_states_in(data: bytes) -> int:
    """How many RobotStates a payload holds (``split_robot_states``), 0 if it is not one or a batch of them;
    cheap: each message's header is looked at, none is copied."""
    ends = _robot_state_ends(data)
    return len(ends) if ends is not None else 0


def robot_state_values(data: bytes) -> tuple[int, int, tuple[float, ...], tuple[float, ...], Vec3,
                                             tuple[float, float, float, float]]:
    """(seq, sample_time_ns, q, qd, position, orientation) of an encoded RobotState in one unpack, without the
    message object (the recorder's 1 kHz streams); ``WireError`` as ``decode``."""
    n = data[_HEADER.size] if len(data) > _HEADER.size else 17
    if n <= 16 and len(data) == _ROBOT_STATE[n].size:
        values = _ROBOT_STATE[n].unpack(data)
        if values[0] == RobotState.TYPE and values[1] == VERSION:
            return values[2], values[3], *_state_fields(n, values[5:])
    robot_state_time(data)  # says what is wrong
    raise WireError("not a RobotState")


def robot_states_values(data: bytes) -> list[tuple[int, int, tuple[float, ...], tuple[float, ...], Vec3,
                                                   tuple[float, float, float, float]]] | None:
    """``robot_state_values`` of every RobotState of a payload of one or more with the same joint count back to
    back (a batch, ``split_robot_states``), oldest first; None for any other payload (the caller falls back to
    ``split_robot_states``, which says what is wrong). One pass of one compiled unpack: the recorder's 1 kHz
    streams."""
    if len(data) <= _HEADER.size or (n := data[_HEADER.size]) > 16 or len(data) % _ROBOT_STATE[n].size:
        return None
    out = []
    for v in _ROBOT_STATE[n].iter_unpack(data):
        if v[0] != RobotState.TYPE or v[1] != VERSION or v[4] != n:
            return None
        out.append((v[2], v[3], *_state_fields(n, v[5:])))
    return out


def decode_frame(data: bytes) -> FrameHeader:
    """The header of a frame message whose pixels (``stride x height`` bytes at ``FrameHeader.SIZE``) fill the
    rest of the payload exactly; ``WireError`` for anything else."""
    header = decode(data)
    if not isinstance(header, FrameHeader):
        raise WireError(f"message type {type(header).__name__}, expected a FrameHeader")
    if len(data) - FrameHeader.SIZE != header.stride * header.height:
        raise WireError(f"a {header.width}x{header.height} frame (stride {header.stride}) with "
                        f"{len(data) - FrameHeader.SIZE} bytes of pixels")
    return header


def decode(data: bytes) -> Message:
    """Decode any message; for a frame, only the header (the pixels follow at ``FrameHeader.SIZE``)."""
    kind, seq, t = peek_header(data)
    cls = MESSAGE_TYPES.get(kind)
    if cls is None:
        raise WireError(f"unknown message type {kind}")
    body = data[_HEADER.size:]
    if cls is FrameHeader:
        if len(body) < FrameHeader._BODY.size:
            raise WireError("frame header truncated")
        return FrameHeader._decode(seq, t, body)
    return cls._decode(seq, t, body)
