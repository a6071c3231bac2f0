"""Serial velocity frame: COBS + CRC-32 framing, resynchronisation and exact counters."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rt_pipeline.wire.messages import CameraVelocity
from rt_pipeline.wire.velocity_frame import FRAME_SIZE, MAX_ENCODED_SIZE, Decoder, cobs_decode, cobs_encode, encode

floats = st.floats(allow_nan=False, allow_infinity=False, width=64)
samples = st.builds(
    CameraVelocity,
    seq=st.integers(0, 2**32 - 1),
    sample_time_ns=st.integers(-(2**63), 2**63 - 1),
    v_c=st.tuples(floats, floats, floats),
    omega=st.tuples(floats, floats, floats),
)


PERIOD_NS = 33_333_333  # 30 Hz


def sample(seq: int, t: int = 0, v=(0.01, 0.05, 0.0), w=(0.0, 0.0, -0.05)) -> CameraVelocity:
    return CameraVelocity(seq, t, v, w)


@given(st.binary(max_size=800))
def test_cobs_round_trip_and_no_zero_inside(data: bytes) -> None:
    encoded = cobs_encode(data)
    assert 0 not in encoded
    assert cobs_decode(encoded) == data


@given(samples)
def test_frame_round_trip(s: CameraVelocity) -> None:
    frame = encode(s)
    assert frame.startswith(b"\x00") and frame.endswith(b"\x00") and frame.count(0) == 2
    assert len(frame) == FRAME_SIZE and len(frame) - 1 <= MAX_ENCODED_SIZE
    decoder = Decoder()
    assert decoder.feed(frame) == [s]
    assert decoder.frames_ok == 1
    trailing_only = Decoder()  # a sender that writes only the trailing delimiter
    assert trailing_only.feed(frame[1:]) == [s] and trailing_only.framing_errors == 0


@pytest.mark.parametrize("seed", range(20))
def test_garbage_before_a_frame_costs_only_itself(seed: int) -> None:
    """0 to 40 random bytes (zeros included) before each of 50 frames: every frame is decoded."""
    rnd = random.Random(seed)
    start = rnd.getrandbits(62)  # a stream's stamps follow its clock (time_jumps otherwise)
    items = [CameraVelocity(i, start + i * PERIOD_NS, tuple(rnd.uniform(-1, 1) for _ in range(3)),
                            tuple(rnd.uniform(-1, 1) for _ in range(3))) for i in range(50)]
    stream = b"".join(rnd.randbytes(rnd.randint(0, 40)) + encode(s) for s in items)
    decoder = Decoder()
    assert decoder.feed(stream) == items
    assert decoder.sequence_gaps == decoder.duplicates == decoder.reordered == 0


@given(st.lists(samples, min_size=1, max_size=20), st.integers(0, 2**32 - 1), st.randoms(use_true_random=False))
def test_any_chunking_of_the_stream_gives_the_same_samples(items, start, rnd) -> None:
    t0 = items[0].sample_time_ns // 2  # a stream's stamps follow its clock (time_jumps otherwise)
    items = [CameraVelocity((start + i) % 2**32, t0 + i * PERIOD_NS, s.v_c, s.omega) for i, s in enumerate(items)]
    stream = b"".join(encode(s) for s in items)
    decoder = Decoder()
    out, i = [], 0
    while i < len(stream):
        n = rnd.randint(1, 40)
        out += decoder.feed(stream[i:i + n])
        i += n
    assert out == items


def test_every_single_bit_flip_in_a_valid_frame_is_rejected() -> None:
    rng = random.Random(3)
    for k in range(40):
        s = sample(k, rng.getrandbits(62), tuple(rng.uniform(-1, 1) for _ in range(3)),
                   tuple(rng.uniform(-1, 1) for _ in range(3)))
        frame = encode(s)
        body = frame[:-1]
        for byte in range(len(body)):
            for bit in range(8):
                bad = bytearray(body)
                bad[byte] ^= 1 << bit
                decoder = Decoder()
                out = decoder.feed(bytes(bad) + b"\x00" + encode(sample(k + 1)))
                assert out == [sample(k + 1)], (k, byte, bit)  # rejected, and the next frame still decodes
                rejected = decoder.crc_errors + decoder.framing_errors
                assert rejected >= 1 and decoder.frames_ok == 1


def test_garbage_between_frames_loses_only_the_frames_it_touches() -> None:
    rng = random.Random(11)
    stream, expected = bytearray(), []
    for seq in range(300):
        frame = encode(sample(seq, seq * 33_333_333))
        if seq % 10 == 3:  # garbage written over this frame's middle: this one is lost
            cut = rng.randint(5, 60)
            frame = frame[:cut] + bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 30))) + frame[cut:]
        else:
            expected.append(sample(seq, seq * 33_333_333))
        if seq % 7 == 0:  # garbage between frames (may contain zeros): it touches no frame
            stream += bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 50))) + b"\x00"
        stream += frame
    decoder = Decoder()
    out = decoder.feed(bytes(stream))
    assert out == expected
    assert decoder.sequence_gaps == 30  # the 30 corrupted frames are missing from the sequence


def test_ten_megabytes_of_noise_without_a_delimiter_keep_the_buffer_bounded() -> None:
    rng = random.Random(5)
    decoder = Decoder()
    chunk = bytes((rng.getrandbits(8) | 1) for _ in range(65536))  # odd bytes: never zero
    peak = 0
    for _ in range(160):  # 10.5 MB
        assert decoder.feed(chunk) == []
        peak = max(peak, decoder.buffered)
    assert peak <= decoder.max_frame
    assert decoder.framing_errors == 1  # one over-long run, counted once
    assert decoder.feed(b"\x00" + encode(sample(1))) == [sample(1)]  # and back in step


def test_sequence_gaps_duplicates_reordering_and_non_finite_are_counted_exactly() -> None:
    decoder = Decoder()
    seqs = [0, 1, 2, 5, 5, 6, 4, 10, 11]  # gap of 2 (3, 4), dup 5, 4 reordered, gap of 3 (7, 8, 9)
    out = decoder.feed(b"".join(encode(sample(s)) for s in seqs))
    assert [s.seq for s in out] == [0, 1, 2, 5, 6, 10, 11]
    assert (decoder.sequence_gaps, decoder.duplicates, decoder.reordered) == (5, 1, 1)
    bad_values = [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, -math.inf)]
    for i, v in enumerate(bad_values):
        assert decoder.feed(encode(sample(12 + i, v=v))) == []
    assert decoder.feed(encode(sample(20, w=(math.nan, 0.0, 0.0)))) == []
    assert decoder.non_finite == 4
    assert decoder.feed(encode(sample(21))) == [sample(21)]
    assert decoder.sequence_gaps == 5 + 9  # 12..20 were never accepted


def test_sequence_numbers_wrap_around() -> None:
    decoder = Decoder()
    out = decoder.feed(b"".join(encode(sample(s % 2**32)) for s in (2**32 - 2, 2**32 - 1, 2**32, 2**32 + 1)))
    assert [s.seq for s in out] == [2**32 - 2, 2**32 - 1, 0, 1]
    assert decoder.sequence_gaps == 0 and decoder.reordered == 0


@settings(max_examples=300)
@given(st.binary(max_size=2000))
def test_arbitrary_bytes_never_raise(data: bytes) -> None:
    decoder = Decoder()
    decoder.feed(data)
    assert decoder.buffered <= decoder.max_frame
    assert decoder.feed(b"\x00" + encode(sample(7))) == [sample(7)] or decoder.duplicates + decoder.reordered > 0


@pytest.mark.parametrize("version", [0, 2, 255])
def test_wrong_version_is_a_framing_error(version: int) -> None:
    import struct
    import zlib

    body = struct.pack("<BIq6d", version, 1, 0, 0, 0, 0, 0, 0, 0)
    frame = cobs_encode(body + struct.pack("<I", zlib.crc32(body))) + b"\x00"
    decoder = Decoder()
    assert decoder.feed(frame) == []
    assert decoder.framing_errors == 1


def frames(seqs) -> bytes:
    return b"".join(encode(CameraVelocity(s % 2**32, 1_000 + k, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
                    for k, s in enumerate(seqs))


def test_a_sender_that_restarts_is_followed_after_three_frames() -> None:
    decoder = Decoder()
    got = decoder.feed(frames(list(range(9000)) + list(range(50))))  # it restarted at 0 after 9000 frames
    assert [g.seq for g in got] == list(range(9000)) + list(range(2, 50))
    assert decoder.resyncs == 1 and decoder.reordered == 2 and decoder.sequence_gaps == 0


def test_one_stray_frame_far_ahead_is_dropped_and_changes_nothing() -> None:
    decoder = Decoder()
    got = decoder.feed(frames([0, 1, 2, 2**30, 3, 4, 5]))
    assert [g.seq for g in got] == [0, 1, 2, 3, 4, 5]
    assert decoder.sequence_jumps == 1 and decoder.reordered == decoder.resyncs == 0


def test_a_stray_frame_a_little_ahead_costs_two_genuine_ones() -> None:
    """Within MAX_SEQ_GAP it is taken as a gap; the genuine stream, now behind, is taken back after three."""
    decoder = Decoder()
    got = decoder.feed(frames([0, 1, 2, 100, 3, 4, 5, 6]))
    assert [g.seq for g in got] == [0, 1, 2, 100, 5, 6]
    assert decoder.reordered == 2 and decoder.resyncs == 1
