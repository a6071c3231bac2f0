"""The streaming Decoder fuzzed: arbitrary bytes, arbitrary chunking, never raises, bounded, and back in step."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from rt_pipeline.wire.messages import CameraVelocity
from rt_pipeline.wire.velocity_frame import MAX_ENCODED_SIZE, Decoder, encode


def sample(seq: int, v=(0.01, 0.05, 0.0), w=(0.0, 0.0, -0.05)) -> CameraVelocity:
    return CameraVelocity(seq % 2**32, seq * 33_333_333, v, w)


def feed_in_chunks(decoder: Decoder, data: bytes, cuts: list[int]) -> list[CameraVelocity]:
    """Feed ``data`` cut at the given positions; the buffer must stay bounded after every feed."""
    out, start = [], 0
    for cut in [*sorted(c % (len(data) + 1) for c in cuts), len(data)]:
        out += decoder.feed(data[start:max(cut, start)])
        start = max(cut, start)
        assert decoder.buffered <= decoder.max_frame
    return out


chunk_cuts = st.lists(st.integers(0, 10_000), max_size=30)
garbage = st.one_of(st.binary(max_size=400),
                    st.binary(min_size=1, max_size=400).map(lambda b: b.replace(b"\x00", b"\x01")),  # no delimiter
                    st.lists(st.sampled_from([0, 1, 2, 0xFF, 0x42]), max_size=200).map(bytes))  # COBS-ish codes


@settings(max_examples=300, deadline=None)
@given(garbage, chunk_cuts, st.integers(0, 2**32 - 1))
def test_arbitrary_bytes_any_chunking_never_raise_and_a_frame_after_a_delimiter_decodes(data, cuts, seq) -> None:
    whole = Decoder()
    expected = whole.feed(data)
    decoder = Decoder()
    assert feed_in_chunks(decoder, data, cuts) == expected
    assert decoder.counters() == whole.counters()  # chunking changes nothing, counters included
    good = sample(expected[-1].seq + 1 if expected else seq)  # (random bytes never hold a valid frame)
    assert decoder.feed(b"\x00" + encode(good)) == [good]
    assert decoder.frames_ok == len(expected) + 1


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.tuples(st.just("frame"), st.just(b"")), st.tuples(st.just("junk"), garbage)),
                max_size=25), chunk_cuts)
def test_every_frame_is_decoded_whatever_garbage_is_around(segments, cuts) -> None:
    """A frame starts with its own delimiter, so garbage before it costs only the garbage."""
    stream, expected, seq = bytearray(), [], 0
    for kind, junk in segments:
        if kind == "junk":
            stream += junk
            continue
        s = sample(seq)
        seq += 1
        expected.append(s)
        stream += encode(s)
    decoder = Decoder()
    assert feed_in_chunks(decoder, bytes(stream), cuts) == expected
    assert decoder.sequence_gaps == decoder.duplicates == decoder.reordered == 0


values = st.floats(width=64)  # NaN, +-Inf, huge, tiny, -0.0


@settings(max_examples=300, deadline=None)
@given(st.tuples(values, values, values), st.tuples(values, values, values), st.floats(0.0, 1e3),
       st.none() | st.floats(0.0, 1e3))
def test_each_frame_is_accepted_or_counted_once_as_non_finite_or_out_of_range(v, w, max_abs, max_abs_omega) -> None:
    decoder = Decoder(max_abs=max_abs, max_abs_omega=max_abs_omega)
    s = sample(5, v, w)
    out = decoder.feed(encode(s))
    w_limit = max_abs if max_abs_omega is None else max_abs_omega
    if not all(math.isfinite(x) for x in (*v, *w)):
        assert (out, decoder.non_finite, decoder.out_of_range) == ([], 1, 0)
    elif any(abs(x) > max_abs for x in v) or any(abs(x) > w_limit for x in w):
        assert (out, decoder.non_finite, decoder.out_of_range) == ([], 0, 1)
    else:
        assert out == [s] and decoder.frames_ok == 1
    assert decoder.crc_errors == decoder.framing_errors == 0
    good = sample(6, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # within any limit
    assert decoder.feed(encode(good)) == [good]  # a rejected value does not disturb the stream


def test_without_max_abs_any_finite_value_is_accepted() -> None:
    s = sample(1, (1e300, -1e300, 0.0), (1e9, 0.0, 0.0))
    decoder = Decoder()
    assert decoder.feed(encode(s)) == [s] and decoder.out_of_range == 0


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 30), st.integers(0, 255).filter(bool), chunk_cuts)
def test_long_runs_without_a_delimiter_are_counted_once_each(runs, byte, cuts) -> None:
    run = bytes([byte]) * (MAX_ENCODED_SIZE + 1)
    data = b"\x00".join([run] * runs) + b"\x00"
    decoder = Decoder()
    feed_in_chunks(decoder, data, cuts)
    assert decoder.framing_errors == runs and decoder.buffered == 0
