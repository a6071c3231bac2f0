"""Serial frame for camera velocities, PUMA workstation -> main workstation (docs/WIRE.md).

Layout of one frame on the wire::

    0x00 COBS( version:u8 | seq:u32 | sample_time_ns:i64 | v_c:3 x f64 | omega:3 x f64 | crc32:u32 ) 0x00

little-endian; the CRC-32 (IEEE 802.3, zlib.crc32) covers everything before it. COBS (Cheshire and Baker,
"Consistent Overhead Byte Stuffing", IEEE/ACM ToN 1999) removes every zero byte from the frame, so 0x00 is a
delimiter that cannot occur inside a frame. A frame starts and ends with one: garbage before a frame (line
noise, a port opened mid-stream) is closed by the frame's leading 0x00 and costs only itself. A sender that
writes only the trailing delimiter is decoded too (an empty block between two delimiters is no frame).
65 payload bytes become 68 on the wire (5.9 ms at 115200 baud, 8N1).

v_c (m/s) and omega (rad/s) are the camera's velocity relative to the world expressed in the camera frame (the
thesis's Eq. 2-3 convention); sample_time_ns is the sender's clock at the encoder sample (the receiver places
it on its own clock, ``rt_pipeline.rt.arrival_clock``). Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
import struct
import zlib

from rt_pipeline.wire.messages import CameraVelocity

VERSION = 1
_BODY = struct.Struct("<BIq6d")
_CRC = struct.Struct("<I")
PAYLOAD_SIZE = _BODY.size + _CRC.size  # 65
MAX_ENCODED_SIZE = PAYLOAD_SIZE + PAYLOAD_SIZE // 254 + 2  # COBS overhead + one delimiter: the longest block
DELIMITER = b"\x00"
FRAME_SIZE = PAYLOAD_SIZE + PAYLOAD_SIZE // 254 + 3  # on the wire: both delimiters, 68 bytes
#: the plausible twist of a camera on a lab arm: a component of v_c (m/s) or omega (rad/s) beyond these is
#: counted and dropped by the receiver (link.max_speed_mps, link.max_rate_radps)
PLAUSIBLE_SPEED_MPS = 2.0
PLAUSIBLE_RATE_RADPS = 5.0
SEQ_MODULUS = 1 << 32
#: the longest run of lost sequence numbers taken as a gap (100 s at 30 Hz); a longer step forward is a jump
MAX_SEQ_GAP = 3000
#: frames in a row, consecutive among themselves, that make a jump a new start of the sender (a restart)
RESYNC_RUN = 3
#: the stream's own clock: a frame that follows the sequence is stamped at most this much per sequence number,
#: plus ``MAX_SENDER_PAUSE_NS``, after the last accepted one (a sender of 1 Hz or faster, that may have stalled),
#: and at most this much before it; else a time jump
MAX_SAMPLE_INTERVAL_NS = 1_000_000_000
#: the longest stall of a sender whose next frame still follows on its clock (as MAX_SEQ_GAP: 100 s)
MAX_SENDER_PAUSE_NS = 100_000_000_000
COUNTER_NAMES = ("frames_ok", "crc_errors", "framing_errors", "sequence_gaps", "duplicates", "reordered",
                 "sequence_jumps", "time_jumps", "resyncs", "non_finite", "out_of_range", "bytes_in")


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data`` (no trailing delimiter)."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Decode one COBS block (without its delimiter); raises ValueError if it is malformed."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        end = i + code
        if code == 0 or end > n:
            raise ValueError("malformed COBS block")
        chunk = data[i + 1:end]
        if 0 in chunk:
            raise ValueError("zero byte inside a COBS block")
        out += chunk
        i = end
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)


def wire_time_ns(n_bytes: int, baudrate: int) -> int:
    """Time n bytes take on a serial line at 8N1 (start bit, 8 data bits, stop bit: 10 bit times a byte)."""
    return n_bytes * 10 * 1_000_000_000 // baudrate


def encode(sample: CameraVelocity) -> bytes:
    """Encode a sample as one frame delimited on both sides (``FRAME_SIZE`` bytes)."""
    body = _BODY.pack(VERSION, sample.seq % SEQ_MODULUS, sample.sample_time_ns, *sample.v_c, *sample.omega)
    return DELIMITER + cobs_encode(body + _CRC.pack(zlib.crc32(body))) + DELIMITER


class Decoder:
    """Streaming decoder: ``feed(bytes) -> [CameraVelocity, ...]``; never raises on bad input.

    Counters (attributes): frames_ok, crc_errors, framing_errors (bad COBS, wrong length or version, or an
    over-long run without a delimiter), sequence_gaps (number of sequence numbers skipped), duplicates
    (the same sequence number again), reordered (older than the last one; dropped), sequence_jumps (more than
    ``MAX_SEQ_GAP`` ahead of the last one: a stray or forged frame; dropped), time_jumps (a seq that follows, but
    a stamp more than ``MAX_SENDER_PAUSE_NS`` + ``MAX_SAMPLE_INTERVAL_NS`` per sequence step after the last
    accepted one, or more than ``MAX_SAMPLE_INTERVAL_NS`` before it: a stray or forged frame; dropped, so that it
    cannot take the sequence from the genuine frames),
    resyncs (``RESYNC_RUN`` frames in a row, consecutive among themselves, that are older or jumped: a sender
    that restarted; the sequence starts again from the last of them, which is accepted), non_finite (a valid frame
    carrying NaN or Inf; dropped), out_of_range (a valid, finite frame with a component of v_c beyond
    ``max_abs`` m/s or of omega beyond ``max_abs_omega`` rad/s (default: ``max_abs``); dropped; off unless
    ``max_abs`` is given), bytes_in. The buffer never holds more than ``max_frame`` bytes: an over-long run is
    dropped and counted once, and decoding resumes after the next delimiter. A frame rejected for its values
    (non_finite, out_of_range) does not advance the sequence: the next accepted frame counts it as a gap.
    """

    def __init__(self, max_frame: int = MAX_ENCODED_SIZE, max_abs: float | None = None,
                 max_abs_omega: float | None = None) -> None:
        self.max_frame = max_frame
        self.max_abs = max_abs
        self.max_abs_omega = max_abs if max_abs_omega is None else max_abs_omega
        self._buffer = bytearray()
        self._overflowing = False
        self._last_seq: int | None = None
        self._last_t_ns = 0
        self._run_last: int | None = None  # the newest of the frames in a row that did not follow the sequence
        self._run = 0
        self.frames_ok = 0
        self.crc_errors = 0
        self.framing_errors = 0
        self.sequence_gaps = 0
        self.duplicates = 0
        self.reordered = 0
        self.sequence_jumps = 0
        self.time_jumps = 0
        self.resyncs = 0
        self.non_finite = 0
        self.out_of_range = 0
        self.bytes_in = 0

    @property
    def buffered(self) -> int:
        return len(self._buffer)

    def feed(self, data: bytes) -> list[CameraVelocity]:
        self.bytes_in += len(data)
        samples: list[CameraVelocity] = []
        start = 0
        while True:
            end = data.find(0, start)
            if end < 0:
                self._append(data[start:])
                return samples
            self._append(data[start:end])
            if self._overflowing:
                self._overflowing = False  # the over-long run ends here; it was counted once
            elif self._buffer:
                sample = self._decode_frame(bytes(self._buffer))
                if sample is not None:
                    samples.append(sample)
            self._buffer.clear()
            start = end + 1

    def _append(self, chunk: bytes) -> None:
        if self._overflowing or not chunk:
            return
        if len(self._buffer) + len(chunk) > self.max_frame:
            self._buffer.clear()
            self._overflowing = True
            self.framing_errors += 1
            return
        self._buffer += chunk

    def _decode_frame(self, frame: bytes) -> CameraVelocity | None:
        try:
            payload = cobs_decode(frame)
        except ValueError:
            self.framing_errors += 1
            return None
        if len(payload) != PAYLOAD_SIZE:
            self.framing_errors += 1
            return None
        body, (crc,) = payload[: _BODY.size], _CRC.unpack_from(payload, _BODY.size)
        if zlib.crc32(body) != crc:
            self.crc_errors += 1
            return None
        version, seq, t_ns, vx, vy, vz, wx, wy, wz = _BODY.unpack(body)
        if version != VERSION:
            self.framing_errors += 1
            return None
        values = (vx, vy, vz, wx, wy, wz)
        if not all(math.isfinite(v) for v in values):
            self.non_finite += 1
            return None
        if self._out_of_range(values):
            self.out_of_range += 1
            return None
        if not self._accept_sequence(seq, t_ns):
            return None
        self.frames_ok += 1
        return CameraVelocity(seq, t_ns, (vx, vy, vz), (wx, wy, wz))

    def _out_of_range(self, values: tuple[float, ...]) -> bool:
        v_limit, w_limit = self.max_abs, self.max_abs_omega
        if v_limit is not None and any(abs(v) > v_limit for v in values[:3]):
            return True
        return w_limit is not None and any(abs(w) > w_limit for w in values[3:])

    def counters(self) -> dict[str, int]:
        """All counters by name (the attributes above), e.g. for a log line or a test's comparison."""
        return {name: getattr(self, name) for name in COUNTER_NAMES}

    def _accept_sequence(self, seq: int, t_ns: int) -> bool:
        last = self._last_seq
        if last is None:
            self._last_seq, self._last_t_ns = seq, t_ns
            return True
        step = (seq - last) % SEQ_MODULUS
        if step == 0:
            self.duplicates += 1
            return False
        on_clock = -MAX_SAMPLE_INTERVAL_NS <= t_ns - self._last_t_ns <= step * MAX_SAMPLE_INTERVAL_NS \
            + MAX_SENDER_PAUSE_NS
        if step <= MAX_SEQ_GAP and on_clock:
            self.sequence_gaps += step - 1
            self._last_seq, self._last_t_ns, self._run = seq, t_ns, 0
            return True
        # older than the last, too far ahead, or off the stream's clock: one stray frame, or the first of a
        # sender that started again
        self._run = self._run + 1 if self._run and seq == (self._run_last + 1) % SEQ_MODULUS else 1
        self._run_last = seq
        if self._run >= RESYNC_RUN:
            self.resyncs += 1
            self._last_seq, self._last_t_ns, self._run = seq, t_ns, 0
            return True
        if step <= MAX_SEQ_GAP:
            self.time_jumps += 1
        elif step >= SEQ_MODULUS // 2:
            self.reordered += 1
        else:
            self.sequence_jumps += 1
        return False
        if step <= MAX_SEQ_GAP:
            self.sequence_gaps += step - 1
            self._last_seq, self._run = seq, 0
            return True
        # older than the last, or too far ahead: one stray frame, or the first of a sender that started again
        self._run = self._run + 1 if self._run and seq == (self._run_last + 1) % SEQ_MODULUS else 1
        self._run_last = seq
        if self._run >= RESYNC_RUN:
            self.resyncs += 1
            self._last_seq, self._run = seq, 0
            return True
        if step >= SEQ_MODULUS // 2:
            self.reordered += 1
        else:
            self.sequence_jumps += 1
        return False
