"""The MCAP writer: what it writes, the ``mcap`` library reads back (both readers, every CRC checked) as the
same messages, statistics and metadata as the library's own ``Writer`` writes; a file cut anywhere reads up to
the cut; and the frames' CDR is what a ROS 2 decoder makes of the schema it names."""

from __future__ import annotations

import io

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import NonSeekingReader, SeekingReader, make_reader
from mcap.writer import CompressionType, Writer
from mcap_ros2._dynamic import generate_dynamic
from mcap_ros2.decoder import DecoderFactory

from rt_pipeline.io.mcap_writer import McapWriter
from rt_pipeline.io.recorder import IMAGE_DEFINITION, IMAGE_SCHEMA_NAME, decode_image_cdr, encode_image_cdr
from rt_pipeline.wire.messages import FrameHeader

CHANNELS = (("rtp/a", "json", True), ("rtp/b", "json", True), ("rtp/frames", "cdr", False))


def _write_both(messages, chunk_size: int, metadata=()) -> tuple[bytes, bytes]:
    """The same channels, messages and metadata through this writer and through the library's."""
    ours, theirs = io.BytesIO(), io.BytesIO()
    w = McapWriter(ours, chunk_size=chunk_size)
    lib = Writer(theirs, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    lib.start(profile="", library="rt_pipeline")
    ids = []
    for topic, encoding, compressed in CHANNELS:
        s = w.register_schema(f"s.{topic}", "jsonschema", b"{}")
        ls = lib.register_schema(f"s.{topic}", "jsonschema", b"{}")
        ids.append((w.register_channel(topic, encoding, s, compressed=compressed),
                    lib.register_channel(topic, encoding, ls)))
    for name, values in metadata:
        w.add_metadata(name, values)
        lib.add_metadata(name, values)
    for k, (channel, log_time, publish_time, sequence, data) in enumerate(messages):
        a, b = ids[channel]
        w.add_message(a, log_time, publish_time, sequence, data)
        lib.add_message(b, log_time=log_time, data=data, publish_time=publish_time, sequence=sequence)
        if k == len(messages) // 2 and metadata:  # metadata in the middle of the data too
            w.add_metadata("mid", {"k": str(k)})
            lib.add_metadata("mid", {"k": str(k)})
    w.finish()
    lib.finish()
    return ours.getvalue(), theirs.getvalue()


def _messages(rng: np.random.Generator, n: int) -> list[tuple[int, int, int, int, bytes]]:
    out, t = [], 1_000_000_000_000
    for k in range(n):
        t += int(rng.integers(0, 2_000_000))
        channel = int(rng.choice(3, p=(0.5, 0.4, 0.1)))
        size = int(rng.integers(3_000, 20_000)) if channel == 2 else int(rng.integers(0, 400))
        log_time = t - int(rng.integers(0, 3_000_000))  # a little out of order, as receipt times are
        out.append((channel, log_time, t, k, rng.bytes(size)))
    return out


def _by_topic(reader) -> dict[str, list[tuple]]:
    out: dict[str, list[tuple]] = {}
    for schema, channel, m in reader.iter_messages(log_time_order=False):
        out.setdefault(channel.topic, []).append(
            (schema.name, channel.message_encoding, m.log_time, m.publish_time, m.sequence, m.data))
    return out


def _in_log_time_order(data: bytes) -> list[tuple]:
    return [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
            for _s, c, m in SeekingReader(io.BytesIO(data)).iter_messages(log_time_order=True)]


@pytest.mark.parametrize("chunk_size", [1 << 12, 1 << 16, 4 << 20])
def test_the_library_reads_what_its_own_writer_would_have_written(chunk_size):
    messages = _messages(np.random.default_rng(chunk_size), 600)
    metadata = [("rtp.config", {"json": '{"a": 1}'}), ("rtp.run", {"seed": "4", "mode": '"lockstep"'})]
    ours, theirs = _write_both(messages, chunk_size, metadata)
    # the streaming reader, CRCs checked: each topic's messages in the order they were given (file order)
    assert _by_topic(NonSeekingReader(io.BytesIO(ours), validate_crcs=True)) == \
        _by_topic(NonSeekingReader(io.BytesIO(theirs), validate_crcs=True))
    # the seeking reader (summary, chunk and message indexes): every message in log-time order
    assert _in_log_time_order(ours) == _in_log_time_order(theirs)
    a, b = (SeekingReader(io.BytesIO(d), validate_crcs=True) for d in (ours, theirs))
    sa, sb = a.get_summary(), b.get_summary()
    assert sa.statistics.message_count == sb.statistics.message_count == len(messages)
    assert sa.statistics.channel_message_counts == sb.statistics.channel_message_counts
    assert (sa.statistics.message_start_time, sa.statistics.message_end_time) == \
        (sb.statistics.message_start_time, sb.statistics.message_end_time) == \
        (min(m[1] for m in messages), max(m[1] for m in messages))
    assert {c.topic for c in sa.channels.values()} == {c[0] for c in CHANNELS}
    assert [(m.name, m.metadata) for m in a.iter_metadata()] == [(m.name, m.metadata) for m in b.iter_metadata()]
    # frames are stored, the rest compressed; several chunks of each when they are small
    compressions = {ci.compression for ci in sa.chunk_indexes}
    assert compressions == {"zstd", ""}
    if chunk_size < 1 << 16:
        assert sa.statistics.chunk_count > 10


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), cut=st.floats(0.0, 1.0))
def test_a_file_cut_anywhere_reads_up_to_the_cut(seed, cut):
    messages = _messages(np.random.default_rng(seed), 150)
    ours, _ = _write_both(messages, 1 << 13)
    end = int(cut * len(ours))
    got: dict[str, list[tuple]] = {}
    try:
        reader = NonSeekingReader(io.BytesIO(ours[:end]), validate_crcs=True)
        for _s, channel, m in reader.iter_messages(log_time_order=False):
            got.setdefault(channel.topic, []).append((m.log_time, m.sequence, m.data))
    except Exception:  # the cut: what came before it is what counts
        pass
    for topic_index, (topic, _enc, _c) in enumerate(CHANNELS):
        given_ = [(m[1], m[3], m[4]) for m in messages if m[0] == topic_index]
        read = got.get(topic, [])
        assert read == given_[:len(read)]  # a prefix of the topic's messages, nothing altered or reordered


def test_a_file_with_no_messages_is_valid():
    out = io.BytesIO()
    w = McapWriter(out)
    w.add_metadata("rtp.config", {"json": "{}"})
    w.finish()
    reader = SeekingReader(io.BytesIO(out.getvalue()), validate_crcs=True)
    assert reader.get_summary().statistics.message_count == 0
    assert [m.name for m in reader.iter_metadata()] == ["rtp.config"]
    assert list(NonSeekingReader(io.BytesIO(out.getvalue()), validate_crcs=True).iter_messages()) == []


def test_a_channel_needs_a_registered_schema():
    w = McapWriter(io.BytesIO())
    with pytest.raises(ValueError, match="no schema with id 3"):
        w.register_channel("rtp/x", "json", 3)


OUR_FIELDS = "uint32 seq\nint64 exposure_ns\n"
#: sensor_msgs/msg/Image as ROS 2 defines it: the recorder's definition without the two fields it appends
STANDARD_IMAGE = IMAGE_DEFINITION.replace(OUR_FIELDS, "")


@pytest.mark.parametrize("width,height", [(16, 12), (13, 7), (5, 3), (640, 480)])
def test_frames_are_sensor_msgs_image_to_a_ros2_decoder(width, height):
    from rt_pipeline.io.recorder import Recorder, read_recording

    rng = np.random.default_rng(width)
    img = rng.integers(0, 256, (height, width), dtype=np.uint8)
    header = FrameHeader(41, 1_000_123_456_789, width, height, width, FrameHeader.GREY8, 7_000_001)
    data = encode_image_cdr(header, img.tobytes())
    # the standard definition reads the standard fields (ours come after them)
    assert OUR_FIELDS in IMAGE_DEFINITION and STANDARD_IMAGE.startswith("std_msgs/Header header\nuint32 height")
    standard = generate_dynamic(IMAGE_SCHEMA_NAME, STANDARD_IMAGE)[IMAGE_SCHEMA_NAME](data)
    assert (standard.header.stamp.sec, standard.header.stamp.nanosec) == (1000, 123_456_789)
    assert (standard.height, standard.width, standard.step, standard.encoding, standard.is_bigendian) == \
        (height, width, width, "mono8", 0)
    assert bytes(standard.data) == img.tobytes()
    record = decode_image_cdr(data)
    assert (record["seq"], record["exposure_ns"], record["sample_time_ns"]) == (41, 7_000_001, 1_000_123_456_789)
    assert record["data"] == img.tobytes() and (record["width"], record["height"]) == (width, height)
    # in a recording: the schema the file carries decodes every field, ours too
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "f.mcap"
        rec = Recorder(path)
        rec.add("rtp/camera/frame", header.encode() + img.tobytes(), 5)
        rec.close()
        with path.open("rb") as fh:
            decoded = [m for *_, m in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
        assert [(m.seq, m.exposure_ns, bytes(m.data)) for m in decoded] == [(41, 7_000_001, img.tobytes())]
        (got, image), = read_recording(path).frames()
        assert np.array_equal(image, img) and got["seq"] == 41


def test_a_frame_that_is_not_little_endian_cdr_is_refused():
    with pytest.raises(ValueError, match="little-endian plain CDR"):
        decode_image_cdr(b"\x00\x00\x00\x00" + bytes(60))
