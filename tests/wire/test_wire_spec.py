"""docs/WIRE.md implemented from the document alone, as a lab would, and held against the project's code.

The implementation under test here is this file's own: ``struct``, ``zlib``, its own COBS and a bitwise CRC, and
the offsets, types, sizes, CRC parameters and worked example read out of the markdown itself, so that the
document and these tests cannot drift apart. The project's codec is used only on the other side: its ``Decoder``
must accept what this side encodes, this side must decode what the project's encoders produce, and the example
sender (examples/velocity_sender.py, no import of the project) must reach the project's ``SerialReader``
through a real pseudo-terminal pair.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import random
import re
import signal
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import pytest

# the other side only: what the independent implementation below is checked against
from child_process import end_by_pid

from rt_pipeline.core.observers.interface import ObserverStatus
from rt_pipeline.io.serial_link import PtyPair, SerialReader
from rt_pipeline.rt.arrival_clock import ArrivalClock
from rt_pipeline.wire import keys as project_keys
from rt_pipeline.wire import messages as project
from rt_pipeline.wire import qos as project_qos
from rt_pipeline.wire.velocity_frame import FRAME_SIZE, Decoder, wire_time_ns
from rt_pipeline.wire.velocity_frame import encode as project_encode_frame

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "WIRE.md"
EXAMPLE = ROOT / "examples" / "velocity_sender.py"


# -- reading the document ---------------------------------------------------------------------------------------
def sections(text: str) -> dict[str, str]:
    """Heading text (without the #s) -> the section's body up to the next heading of any level."""
    out: dict[str, str] = {}
    heading, body = "", []
    for line in text.splitlines():
        if line.startswith("#"):
            out[heading] = "\n".join(body)
            heading, body = line.lstrip("#").strip(), []
        else:
            body.append(line)
    out[heading] = "\n".join(body)
    return out


def tables(body: str) -> list[list[dict[str, str]]]:
    """Every markdown table of a section body, as rows keyed by the header's cells."""
    found, block = [], []
    for line in [*body.splitlines(), ""]:
        if line.startswith("|"):
            block.append([cell.strip() for cell in line.strip().strip("|").split("|")])
        elif block:
            header, rows = block[0], block[2:]
            found.append([dict(zip(header, row, strict=True)) for row in rows])
            block = []
    return found


def prose(body: str) -> str:
    """The body with its line breaks and indentation folded into single spaces (for the regexes)."""
    return " ".join(body.split())


def hex_block_after(body: str, marker: str) -> bytes:
    """The indented (code) block after the first line that ends with ``marker``, as bytes."""
    lines = body.splitlines()
    lines = lines[next(i for i, line in enumerate(lines) if line.rstrip().endswith(marker)) + 1:]
    while lines and not lines[0].strip():
        lines.pop(0)
    block = []
    for line in lines:
        if not line.startswith("    "):
            break
        block.append(line)
    return bytes.fromhex(" ".join(block))


TEXT = DOC.read_text()
SECTIONS = sections(TEXT)
SERIAL = SECTIONS["Serial velocity frame"]
BUS = SECTIONS["Bus messages"]
MESSAGE_HEADINGS = {int(h.split()[0]): h for h in SECTIONS if re.match(r"\d+ \w+ \(", h)}

#: the document's scalar types as struct codes
TYPE_CODES = {"u8": "B", "i8": "b", "u16": "H", "u32": "I", "u64": "Q", "i64": "q", "f32": "f", "f64": "d"}


def parse_type(text: str, n: int | None) -> tuple[int | None, str]:
    """``u32`` -> (None, "I"); ``3 x f64`` -> (3, "d"); ``n x f64`` -> (n, "d")."""
    m = re.fullmatch(r"(?:(\d+|n) x )?([uif]\d+)", text)
    assert m, f"a type WIRE.md does not define: {text!r}"
    count = m.group(1)
    if count == "n":
        assert n is not None, "n x T before n is known"
        return n, TYPE_CODES[m.group(2)]
    return (int(count) if count else None), TYPE_CODES[m.group(2)]


def evaluate(expr: str, n: int | None = None) -> int:
    """An offset or size of the document: integers and multiples of n, added (``15 + 16n``)."""
    total = 0
    for term in expr.replace(" ", "").split("+"):
        m = re.fullmatch(r"(\d*)(n?)", term)
        assert m and term, f"an offset WIRE.md should not have: {expr!r}"
        if m.group(2):
            assert n is not None
            total += int(m.group(1) or 1) * n
        else:
            total += int(m.group(1))
    return total


# -- the independent implementation: bus messages, from the tables -----------------------------------------------
def decode_fields(rows: list[dict[str, str]], data: bytes, start: int, env: dict[str, int]) -> tuple[dict, int]:
    """Decode one table's fields from ``data``: each at its documented offset, which must follow the previous
    field's end; a field named n binds n for the offsets and counts after it. Returns (values, end)."""
    values: dict = {}
    position = start
    for row in rows:
        offset = evaluate(row["offset"], env.get("n"))
        assert offset == position, f"{row['field']} documented at {row['offset']} = {offset}, follows at {position}"
        count, code = parse_type(row["type"], env.get("n"))
        fmt = "<" + code * (count or 1)
        value = struct.unpack_from(fmt, data, offset)
        values[row["field"]] = value if count is not None else value[0]
        if row["field"] == "n":
            env["n"] = value[0]
        position = offset + struct.calcsize(fmt)
    return values, position


HEADER_ROWS = tables(BUS)[0]


def decode_message(data: bytes) -> tuple[int, dict, int]:
    """(type, every field by the document's name, the end of the body) of one bus message."""
    header, end = decode_fields(HEADER_ROWS, data, 0, {})
    assert end == 14 and "14-byte header" in prose(BUS)
    kind = header["type"]
    body_rows = tables(SECTIONS[MESSAGE_HEADINGS[kind]])[0]
    body, end = decode_fields(body_rows, data, end, {})
    return kind, {**header, **body}, end


def documented_size(kind: int, n: int | None = None) -> int:
    """The size in a message's heading: ``(62 bytes`` or ``(71 + 16n bytes: ...)``."""
    heading = MESSAGE_HEADINGS[kind]
    return evaluate(re.search(r"\(([^:)]*?) bytes", heading).group(1), n)


# -- the independent implementation: the serial frame ------------------------------------------------------------
SERIAL_ROWS = tables(SERIAL)[0]
SERIAL_TEXT = prose(SERIAL)


def reflect(value: int, width: int) -> int:
    return int(f"{value:0{width}b}"[::-1], 2)


def crc_parameters() -> dict[str, int]:
    def hex_after(pattern: str) -> int:
        return int(re.search(pattern + r" (0x[0-9A-Fa-f]+)", SERIAL_TEXT).group(1), 16)

    assert "reflected input and output" in SERIAL_TEXT
    return {"poly": hex_after("polynomial"), "init": hex_after("initial value"), "xorout": hex_after("final XOR"),
            "check": hex_after("`123456789` is")}


def crc32_bitwise(data: bytes, poly: int, init: int, xorout: int) -> int:
    """A reflected 32-bit CRC, one bit at a time (least significant bit first, the reflected polynomial)."""
    rpoly = reflect(poly, 32)
    crc = init
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ rpoly if crc & 1 else crc >> 1
    return crc ^ xorout


def cobs_encode(data: bytes) -> bytes:
    out, group = bytearray(), bytearray()
    for byte in data:
        if byte:
            group.append(byte)
            if len(group) == 254:
                out += bytes([255]) + group
                group.clear()
            continue
        out += bytes([len(group) + 1]) + group
        group.clear()
    return bytes(out + bytes([len(group) + 1]) + group)


def cobs_decode(block: bytes) -> bytes:
    out, i = bytearray(), 0
    while i < len(block):
        code = block[i]
        group = block[i + 1:i + code]
        assert code and len(group) == code - 1 and 0 not in group, "not COBS"
        out += group
        i += code
        if code < 255 and i < len(block):
            out.append(0)
    return bytes(out)


def payload_struct() -> struct.Struct:
    """The payload's fields before the CRC, from the table (each at the offset the table gives)."""
    fmt, position = "<", 0
    for row in SERIAL_ROWS[:-1]:
        assert int(row["offset"]) == position, row
        count, code = parse_type(row["type"], None)
        fmt += code * (count or 1)
        position = struct.calcsize(fmt)
    assert SERIAL_ROWS[-1]["field"] == "crc32" and int(SERIAL_ROWS[-1]["offset"]) == position
    return struct.Struct(fmt)


PAYLOAD = payload_struct()
VERSION = int(SERIAL_ROWS[0]["unit"])
CRC = crc_parameters()


def lab_crc(data: bytes) -> int:
    return crc32_bitwise(data, CRC["poly"], CRC["init"], CRC["xorout"])


def lab_payload(seq: int, t_ns: int, v_c, omega) -> bytes:
    body = PAYLOAD.pack(VERSION, seq % 2**32, t_ns, *v_c, *omega)
    return body + struct.pack("<I", lab_crc(body))


def lab_frame(seq: int, t_ns: int, v_c, omega, leading: bool = True) -> bytes:
    return (b"\x00" if leading else b"") + cobs_encode(lab_payload(seq, t_ns, v_c, omega)) + b"\x00"


def lab_decode_stream(data: bytes) -> list[tuple[int, int, tuple, tuple]]:
    out = []
    for block in data.split(b"\x00"):
        if not block:
            continue
        payload = cobs_decode(block)
        body, (crc,) = payload[:-4], struct.unpack("<I", payload[-4:])
        assert len(payload) == 65 and lab_crc(body) == crc
        version, seq, t, *v = PAYLOAD.unpack(body)
        assert version == VERSION
        out.append((seq, t, tuple(v[:3]), tuple(v[3:])))
    return out


def same(a, b) -> bool:
    """Equal, NaN equal to NaN, element by element for tuples."""
    if isinstance(a, tuple | list):
        return isinstance(b, tuple | list) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return a == b


# -- serial frame ------------------------------------------------------------------------------------------------
def test_the_crc_is_the_documented_one_bitwise_and_as_zlib() -> None:
    assert CRC == {"poly": 0x04C11DB7, "init": 0xFFFFFFFF, "xorout": 0xFFFFFFFF, "check": 0xCBF43926}
    assert lab_crc(b"123456789") == CRC["check"] == 0xCBF43926
    assert zlib.crc32(b"123456789") == CRC["check"]
    rng = random.Random(1)
    for size in (0, 1, 61, 200):
        data = rng.randbytes(size)
        assert lab_crc(data) == zlib.crc32(data)


def test_the_payload_table_gives_the_documented_sizes() -> None:
    assert PAYLOAD.size + 4 == 65 and "The 65-byte payload" in SERIAL_TEXT
    frame = lab_frame(1, 2, (0.1, 0.2, 0.3), (0.4, 0.5, 0.6))
    assert len(frame) == 68 and "68 bytes on the wire" in SERIAL_TEXT
    assert len(frame) - 1 == 67 and "only the trailing delimiter (67 bytes each" in SERIAL_TEXT
    assert len(cobs_encode(lab_payload(1, 2, (0.0,) * 3, (0.0,) * 3))) == 66 and "65 bytes become 66" in SERIAL_TEXT
    assert len(frame) == FRAME_SIZE


def test_the_worked_example_is_what_both_encoders_write() -> None:
    m = re.search(r"Example: seq (\d+), sample_time_ns (-?\d+), v_c \(([^)]*)\), omega \(([^)]*)\)", SERIAL_TEXT)
    seq, t = int(m.group(1)), int(m.group(2))
    v_c = tuple(float(x) for x in m.group(3).split(","))
    omega = tuple(float(x) for x in m.group(4).split(","))
    payload = hex_block_after(SERIAL, "The payload is")
    wire = hex_block_after(SERIAL, "on the wire (68 bytes)")
    crc = int(re.search(r"\(CRC (0x[0-9A-Fa-f]+)\)", SERIAL_TEXT).group(1), 16)
    assert payload == lab_payload(seq, t, v_c, omega)
    assert struct.unpack("<I", payload[61:])[0] == crc == lab_crc(payload[:61])
    assert wire == lab_frame(seq, t, v_c, omega)
    assert wire == project_encode_frame(project.CameraVelocity(seq, t, v_c, omega))
    assert len(wire) == 68 and "on the wire (68 bytes)" in SERIAL_TEXT
    for stream in (wire, wire[1:]):  # both delimiters, and the trailing one only
        decoder = Decoder()
        (s,) = decoder.feed(stream)
        assert (s.seq, s.sample_time_ns, s.v_c, s.omega) == (seq, t, v_c, omega)
        assert decoder.counters()["framing_errors"] == 0


def random_samples(n: int, seed: int) -> list[tuple[int, int, tuple, tuple]]:
    rng = random.Random(seed)
    start = rng.choice([0, 2**32 - n // 2, rng.randrange(2**32)])  # across the wrap too
    out = []
    # a stream's stamps follow its clock (at most 1 s a step, else time_jumps), from either end of the range
    t = rng.choice([-(2**63), rng.randrange(-(2**62), 2**62), 2**63 - 1 - n * 10**9])
    for k in range(n):
        t += rng.choice([0, 1, 33_333_333, rng.randrange(10**9), 10**9]) if k else 0
        values = [rng.choice([rng.uniform(-1.9, 1.9), 0.0, -0.0, 5e-324, 1e-300, 1.0]) for _ in range(6)]
        out.append(((start + k) % 2**32, t, tuple(values[:3]), tuple(values[3:])))
    return out


@pytest.mark.parametrize("leading", [True, False], ids=["both-delimiters", "trailing-only"])
def test_independently_encoded_frames_round_trip_through_the_project_decoder(leading: bool) -> None:
    samples = random_samples(400, seed=7 + leading)
    stream = b"".join(lab_frame(*s, leading=leading) for s in samples)
    decoder, got = Decoder(max_abs=2.0, max_abs_omega=5.0), []
    rng = random.Random(3)
    i = 0
    while i < len(stream):  # arbitrary chunks, as reads of a serial port return them
        step = rng.randint(1, 150)
        got += decoder.feed(stream[i:i + step])
        i += step
    assert [(s.seq, s.sample_time_ns, s.v_c, s.omega) for s in got] == samples
    counters = decoder.counters()
    assert counters.pop("frames_ok") == len(samples) and counters.pop("bytes_in") == len(stream)
    assert set(counters.values()) == {0}, counters


def test_project_frames_decode_with_the_independent_decoder() -> None:
    samples = random_samples(200, seed=11)
    stream = b"".join(project_encode_frame(project.CameraVelocity(*s)) for s in samples)
    assert len(stream) == 68 * len(samples)
    assert lab_decode_stream(stream) == samples


def test_the_receiver_drops_and_counts_as_documented() -> None:
    v, w = (0.1, 0.0, 0.0), (0.0, 0.0, 0.2)
    decoder = Decoder(max_abs=2.0, max_abs_omega=5.0)
    # sequence rules: wrap at 2^32 without a gap, a gap, a duplicate, an older one, the first whatever its seq
    seqs = [2**32 - 2, 2**32 - 1, 0, 2, 2, 1, 3]
    got = decoder.feed(b"".join(lab_frame(s, 33 * k, v, w) for k, s in enumerate(seqs)))
    assert [s.seq for s in got] == [2**32 - 2, 2**32 - 1, 0, 2, 3]
    assert (decoder.sequence_gaps, decoder.duplicates, decoder.reordered) == (1, 1, 1)
    # garbage (no 0x00 in it) before a frame costs only itself, closed by the frame's leading delimiter
    assert [s.seq for s in decoder.feed(bytes(range(1, 21)) + lab_frame(4, 4, v, w))] == [4]
    assert decoder.framing_errors == 1
    # an over-long run without a delimiter: one framing error, then back in step
    assert [s.seq for s in decoder.feed(b"\x55" * 200 + lab_frame(5, 5, v, w))] == [5]
    assert decoder.framing_errors == 2
    # a wrong CRC; a wrong version under a right CRC; NaN; out of range for v_c and for omega
    payload = bytearray(lab_payload(6, 6, v, w))
    payload[20] ^= 0x01
    bad_version = PAYLOAD.pack(2, 6, 6, *v, *w)
    frames = [b"\x00" + cobs_encode(bytes(payload)) + b"\x00",
              b"\x00" + cobs_encode(bad_version + struct.pack("<I", lab_crc(bad_version))) + b"\x00",
              lab_frame(6, 6, (math.nan, 0.0, 0.0), w), lab_frame(6, 6, (0.0, -2.5, 0.0), w),
              lab_frame(6, 6, v, (0.0, 5.5, 0.0)), lab_frame(7, 7, v, w)]
    assert [s.seq for s in decoder.feed(b"".join(frames))] == [7]
    assert (decoder.crc_errors, decoder.framing_errors, decoder.non_finite, decoder.out_of_range) == (1, 3, 1, 2)
    assert decoder.sequence_gaps == 2  # 6 was never accepted: 5 -> 7 skips one, plus the earlier gap
    # frames whose seqs follow but whose stamps are off the stream's clock (an hour ahead, 2 s behind): dropped,
    # and the genuine frames go on as if they had never come
    hour = 3600 * 10**9
    stream = [lab_frame(9, hour, v, w), lab_frame(8, -2 * 10**9, v, w), lab_frame(8, 40, v, w), lab_frame(9, 73, v, w)]
    assert [s.seq for s in decoder.feed(b"".join(stream))] == [8, 9]
    assert (decoder.time_jumps, decoder.sequence_gaps, decoder.resyncs) == (2, 2, 0)
    # a sender that stalled for 60 s goes on: its next frame follows on its clock
    assert [s.seq for s in decoder.feed(lab_frame(10, 73 + 60 * 10**9, v, w))] == [10]
    assert decoder.time_jumps == 2


# -- bus messages ------------------------------------------------------------------------------------------------
def project_messages() -> list[tuple[object, bytes, bytes]]:
    """(message, its encoding by the project, the pixels after it) for one message of every type."""
    robot6 = project.RobotState(7, 123_456_789_012, tuple(0.1 * k - 0.3 for k in range(6)),
                                tuple(-0.01 * k for k in range(6)), (0.5, -0.25, 1.125), (0.5, 0.5, -0.5, 0.5))
    robot2 = project.RobotState(2**32 - 1, -5, (0.25, -1.5), (3.0, -0.0), (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0))
    velocity = project.CameraVelocity(42, 2**62, (0.01, -0.02, 0.03), (0.1, 0.2, -0.3))
    frame = project.FrameHeader(9, 10**15, 5, 3, 8, project.FrameHeader.GREY8, 4_000_000)
    pixels = bytes(range(1, 25))
    estimate = project.Estimate(9, 10**15, (0.1, -0.2, 0.5), (0.2, -0.4, 2.0), (math.nan, math.nan),
                                int(ObserverStatus.TIME_NOT_INCREASING),
                                project.Estimate.FLAG_VELOCITY_STALE | project.Estimate.FLAG_HELD, 301,
                                10**15 + 1, 10**15 + 2, -(2**63))
    health = project.Health(seq=3, sample_time_ns=99, state=project.ProcessState.HELD, ticks=2**64 - 1,
                            missed=17, overruns=2, lateness_p50_us=12.5, lateness_p99_us=80.25,
                            lateness_max_us=1024.0, compute_p50_us=0.125, compute_p99_us=3.5, compute_max_us=-0.0)
    status = project.WorkstationStatus(seq=4, sample_time_ns=100, frames=1, tracked=2, lost=3, estimates=4,
                                       velocities=5, stale_frames=6, held_frames=7, restarts=8,
                                       observer_errors=2**32 - 1)
    out = [(robot6, robot6.encode(), b""),
           (robot2, project.encode_robot_state(robot2.seq, robot2.sample_time_ns, robot2.q, robot2.qd,
                                               robot2.position, robot2.orientation), b""),
           (velocity, velocity.encode(), b""), (frame, frame.encode() + pixels, pixels),
           (estimate, estimate.encode(), b""), (health, health.encode(), b""), (status, status.encode(), b"")]
    return out


MESSAGES = project_messages()


def test_every_message_type_the_project_encodes_is_documented() -> None:
    assert {kind: cls.__name__ for kind, cls in project.MESSAGE_TYPES.items()} == {
        kind: heading.split()[1] for kind, heading in MESSAGE_HEADINGS.items()}
    assert {type(m).TYPE for m, _, _ in MESSAGES} == set(project.MESSAGE_TYPES)


@pytest.mark.parametrize("index", range(len(MESSAGES)),
                         ids=[f"{type(m).__name__}{len(m.q) if hasattr(m, 'q') else ''}" for m, _, _ in MESSAGES])
def test_the_independent_decoder_reads_every_field_of_every_message(index: int) -> None:
    message, data, pixels = MESSAGES[index]
    kind, values, end = decode_message(data)
    assert kind == type(message).TYPE and values["version"] == 1
    n = values.get("n")
    assert end == documented_size(kind, n) == len(data) - len(pixels)
    names = {f.name for f in dataclasses.fields(message)}
    documented = set(values) - {"type", "version", "n"}
    assert documented == names, f"fields the document and the code do not share: {documented ^ names}"
    for name in names:
        assert same(values[name], getattr(message, name)), (name, values[name], getattr(message, name))
    if n is not None:
        assert n == len(message.q)
        for size, joints in re.findall(r"(\d+) for the \S+ n = (\d+)", MESSAGE_HEADINGS[kind]):
            assert documented_size(kind, int(joints)) == int(size)
    if pixels:
        at = int(re.search(r"pixels follow at offset (\d+)", prose(SECTIONS[MESSAGE_HEADINGS[kind]])).group(1))
        assert at == end and len(data) == at + values["stride"] * values["height"]
        for r in range(values["height"]):
            row = data[at + r * values["stride"]:at + r * values["stride"] + values["width"]]
            assert row == pixels[r * values["stride"]:r * values["stride"] + values["width"]]


def meaning(kind: int, field: str) -> str:
    (row,) = [r for r in tables(SECTIONS[MESSAGE_HEADINGS[kind]])[0] if r["field"] == field]
    return row["meaning"]


def test_the_documented_enums_and_flags_are_the_codes() -> None:
    states = dict(re.findall(r"(?<![\w-])(\d+) ([a-z]+)", meaning(project.Health.TYPE, "state")))
    assert {int(k): v for k, v in states.items()} == {s.value: s.name.lower() for s in project.ProcessState}
    status = {int(k) for k in re.findall(r"(?<![\w-])(-?\d+) [a-z]", meaning(project.Estimate.TYPE, "status"))}
    assert status == {s.value for s in ObserverStatus}
    bits = dict(re.findall(r"bit (\d+) ([a-z ]+)", meaning(project.Estimate.TYPE, "flags")))
    flags = {getattr(project.Estimate, name): name[5:].lower().split("_") for name in dir(project.Estimate)
             if name.startswith("FLAG_")}
    assert {1 << int(b) for b in bits} == set(flags)
    for b, text in bits.items():
        assert all(word in text.split() for word in flags[1 << int(b)]), (b, text)


def test_the_keys_table_is_the_code() -> None:
    (rows,) = tables(SECTIONS["Keys"])
    documented = {}
    for row in rows:
        key = row["key"].strip("`")
        priority, congestion = (x.strip() for x in row["QoS (priority, congestion)"].split(","))
        documented[key] = row["message"]
        qos = project_qos.stream_qos(key.replace("<process>", "camera"))
        assert (qos.priority, qos.congestion_control, qos.express) == (priority, congestion, congestion == "BLOCK")
    constants = {v for k, v in vars(project_keys).items() if k.isupper() and isinstance(v, str) and "*" not in v}
    assert constants - {project_keys.PREFIX} <= set(documented)
    assert project_keys.health("puma").replace("puma", "<process>") in documented


def test_the_arrival_clock_places_samples_as_documented() -> None:
    """The *Time base* formula, implemented from the text, against the workstation's ArrivalClock."""
    text = prose(SECTIONS["Time base"])
    window = int(re.search(r"min over the last (\d+) samples", text).group(1))
    reset_ns = round(float(re.search(r"A term more than ([\d.]+) s away from the current minimum", text).group(1))
                     * 1e9)
    reset_after = int(re.search(r"(\d+) outliers in a row", text).group(1))
    w = wire_time_ns(68, 115200)
    assert f"{w / 1e6:.2f} ms at 115200" in text and FRAME_SIZE == 68
    clock = ArrivalClock(w)
    rng = random.Random(5)
    history: list[tuple[int, int]] = []  # (index, bound) since the last restart
    high = 0  # terms in a row above the minimum by more than reset_ns
    offset = 7_000_000_000_000
    for k in range(2000):
        if k == 700:
            offset -= 200_000_000  # the sender's clock stepped 0.2 s forward: followed at once
        if k == 1200:
            offset += 3_000_000_000  # the sender restarted on another clock, 3 s behind: a restart
        t = 1_000_000 + k * 33_333_333
        a = t + offset + w + rng.choice([0, rng.randrange(50_000), rng.randrange(5_000_000)])
        bound = a - w - t
        live = [b for i, b in history if i > k - 1 - window]
        expected = None
        if live and abs(bound - min(live)) > reset_ns:
            high += 1
            if high == reset_after:
                history, high = [], 0
        else:
            high = 0
        if high == 0:
            history.append((k, bound))
            expected = t + min(b for i, b in history if i > k - window)
        assert clock.place(t, a) == expected, k
    assert clock.resets == 1 and clock.outliers == reset_after - 1


# -- the example sender, through a real pseudo-terminal pair -----------------------------------------------------
def collect(reader: SerialReader, n: int, timeout_s: float, proc: subprocess.Popen) -> list:
    """Up to n samples, until the timeout or the sender has exited and nothing more came for 0.2 s."""
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        exited = proc.poll() is not None
        item = reader.channel.get(timeout=0.2 if exited else 0.1)
        if item is not None:
            out.append(item)
        elif exited:
            break
    return out


def run_sender(args: list[str], n: int, stop_after: bool = False) -> tuple[list, Decoder, int, str, int, int]:
    """The example sender on one end of a pty pair, the project's SerialReader on the other: (samples,
    decoder, exit status, stderr, clock before, clock after)."""
    pair = PtyPair()
    reader = SerialReader(pair.url_b, max_abs=(2.0, 5.0)).start()
    proc = None
    try:
        assert reader.opened.wait(5.0)  # opening a port flushes its input: open before anything is sent
        before = time.monotonic_ns()
        proc = subprocess.Popen([sys.executable, str(EXAMPLE), "--port", pair.url_a, *args],
                                stderr=subprocess.PIPE, text=True)
        got = collect(reader, n, timeout_s=20.0, proc=proc)
        if stop_after:
            os.kill(proc.pid, signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
        after = time.monotonic_ns()
        time.sleep(0.1)
        got += reader.channel.drain()  # anything more would be a frame too many
    finally:
        if proc is not None:
            end_by_pid(proc)
        reader.stop()
        pair.close()
    return got, reader.decoder, proc.returncode, err, before, after


def assert_clean(decoder: Decoder, n: int) -> None:
    counters = decoder.counters()
    assert counters.pop("frames_ok") == n
    counters.pop("bytes_in")
    assert set(counters.values()) == {0}, counters


@pytest.mark.realtime
def test_the_example_sender_reaches_the_serial_reader_over_a_pty_pair() -> None:
    twist = (0.01, -0.02, 0.125, 0.1, -0.2, 0.3)
    n, rate = 30, 100.0
    got, decoder, status, err, before, after = run_sender(
        ["--rate-hz", str(rate), "--count", str(n), "--twist", *map(repr, twist)], n)
    assert status == 0, err
    assert [s.seq for s, _ in got] == list(range(n))
    assert all(s.v_c + s.omega == twist for s, _ in got)
    stamps = [s.sample_time_ns for s, _ in got]
    assert before < stamps[0] and stamps[-1] < after  # this machine's CLOCK_MONOTONIC, like ours
    assert all(b > a for a, b in itertools.pairwise(stamps))
    period = 1e9 / rate
    assert stamps[-1] - stamps[0] >= (n - 2) * period  # absolute deadlines, not as fast as it can
    assert all(received >= s.sample_time_ns for s, received in got)
    assert_clean(decoder, n)
    assert f"sent {n}" in err


@pytest.mark.realtime
def test_the_example_sender_follows_a_csv_and_stops_on_sigterm(tmp_path: Path) -> None:
    rate = 50.0
    period_ns = round(1e9 / rate)
    rows = [(k * period_ns / 1e9, 0.01 * k, -0.02 * k, 0.5, 0.1, -0.1 * k, 0.0) for k in range(12)]
    csv_path = tmp_path / "twists.csv"
    csv_path.write_text("t_s,vx,vy,vz,wx,wy,wz\n" + "".join(",".join(map(repr, r)) + "\n" for r in rows))
    got, decoder, status, err, _, _ = run_sender(["--rate-hz", str(rate), "--csv", str(csv_path)], len(rows))
    assert status == 0, err
    # one frame at each row's time, none after the last; a deadline the sender skipped (a busy machine) skips
    # its row, never its seq
    skipped = int(re.search(r"skipped_deadlines (\d+)", err).group(1))
    twists = [s.v_c + s.omega for s, _ in got]
    assert len(twists) == len(rows) - skipped and [s.seq for s, _ in got] == list(range(len(twists)))
    indices = [[r[1:] for r in rows].index(twist) for twist in twists]
    assert indices == sorted(set(indices)) and (skipped or indices == list(range(len(rows))))
    assert_clean(decoder, len(twists))
    # without an end it runs until SIGTERM, then exits cleanly
    got, decoder, status, err, _, _ = run_sender(["--rate-hz", str(rate)], 5, stop_after=True)
    assert status == 0, err
    assert len(got) >= 5 and [s.seq for s, _ in got] == list(range(len(got)))
    assert_clean(decoder, len(got))
