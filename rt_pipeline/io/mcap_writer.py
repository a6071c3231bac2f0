"""A chunked MCAP writer for a recording's traffic: tens of thousands of small messages and a few hundred camera
frames a run (MCAP format version 0, https://mcap.dev/spec).

Why not the ``mcap`` library's ``Writer``: it builds a record object and makes several Python calls per message,
and compresses every chunk alike. A lockstep run records tens of thousands of messages while it shares the cores
with the simulation, so what the writer spends is taken from the run. This writer packs a message with one
``struct`` call into its chunk's buffer, and each channel says whether its chunks are compressed: zstd (level 1)
for the small JSON messages, stored for camera frames, whose sensor noise leaves zstd little to gain for its CPU
(``benchmarks/bench_recorder.py`` times both writers on a run's messages). Reading stays
with the ``mcap`` library; the tests read this writer's files with both of its readers, CRCs checked, beside the
same messages written by its ``Writer``.

Layout: magic, Header, then Schema and Channel records as they are registered and Metadata records as they are
added (outside chunks, so a file cut short still has them before the messages that need them), Chunks each
followed by its MessageIndex records, DataEnd; the summary repeats the schemas and channels, then Statistics,
ChunkIndex and MetadataIndex records and the SummaryOffsets; Footer and magic. A chunk holds one compression
group's messages: chunks of the two groups overlap in time, which the format allows and the readers handle
(the seeking reader merges by log time; the streaming one yields each channel's messages in order).
"""

from __future__ import annotations

import struct
import sys
import zlib
from array import array
from typing import BinaryIO

import zstandard

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX = \
    0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F

_RECORD = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<BQHIQQ")  # record opcode and length, then channel id, sequence, log and publish time
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_LITTLE_ENDIAN = sys.byteorder == "little"


def _string(text: str) -> bytes:
    raw = text.encode()
    return _U32.pack(len(raw)) + raw


def _string_map(values: dict[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in values.items())
    return _U32.pack(len(body)) + body


def _record(opcode: int, body: bytes) -> bytes:
    return _RECORD.pack(opcode, len(body)) + body


def _u64_array(values: list[int]) -> bytes:
    packed = array("Q", values)
    if not _LITTLE_ENDIAN:
        packed.byteswap()
    return packed.tobytes()


class _OpenChunk:
    """The messages of one compression group since its last chunk, as the chunk's uncompressed records."""

    __slots__ = ("compressed", "end", "index", "records", "start")

    def __init__(self, compressed: bool) -> None:
        self.compressed = compressed
        self.records = bytearray()
        self.index: dict[int, list[int]] = {}  # channel id -> [log time, offset in records, ...]
        self.start = 0
        self.end = 0


class McapWriter:
    """Write an MCAP file to ``fh`` (opened for binary writing, positioned at its start).

    ``register_schema`` and ``register_channel`` return ids; ``add_message`` takes a channel id and the message's
    bytes as its channel's encoding has them; ``finish()`` writes the rest of the data section and the summary
    and leaves ``fh`` open. A chunk is written when its records pass ``chunk_size`` bytes, or on ``flush()``.
    """

    def __init__(self, fh: BinaryIO, chunk_size: int = 4 << 20, compression_level: int = 1,
                 profile: str = "", library: str = "rt_pipeline") -> None:
        self._fh = fh
        self._offset = 0
        self._chunk_size = chunk_size
        self._compressor = zstandard.ZstdCompressor(level=compression_level)
        self._schemas: list[bytes] = []  # each record as written, repeated in the summary
        self._channels: list[bytes] = []
        self._channel_chunk: dict[int, _OpenChunk] = {}
        self._open = (_OpenChunk(True), _OpenChunk(False))
        self._counts: dict[int, int] = {}
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._start_time: int | None = None
        self._end_time = 0
        self._finished = False
        self._write(MAGIC)
        self._write(_record(OP_HEADER, _string(profile) + _string(library)))

    def _write(self, data: bytes) -> None:
        self._fh.write(data)
        self._offset += len(data)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A schema (``encoding`` "jsonschema", "ros2msg", ...); ids count from 1."""
        schema_id = len(self._schemas) + 1
        record = _record(OP_SCHEMA, _U16.pack(schema_id) + _string(name) + _string(encoding)
                         + _U32.pack(len(data)) + data)
        self._schemas.append(record)
        self._write(record)
        return schema_id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, compressed: bool = True,
                         metadata: dict[str, str] | None = None) -> int:
        """A channel; ``compressed=False`` stores its chunks as they are (data that zstd cannot shrink)."""
        if not 0 <= schema_id <= len(self._schemas):
            raise ValueError(f"channel {topic!r}: no schema with id {schema_id}")
        channel_id = len(self._channels) + 1
        record = _record(OP_CHANNEL, _U16.pack(channel_id) + _U16.pack(schema_id) + _string(topic)
                         + _string(message_encoding) + _string_map(metadata or {}))
        self._channels.append(record)
        self._channel_chunk[channel_id] = self._open[0 if compressed else 1]
        self._counts[channel_id] = 0
        self._write(record)
        return channel_id

    def add_message(self, channel_id: int, log_time: int, publish_time: int, sequence: int,
                    data: bytes | bytearray | memoryview) -> None:
        chunk = self._channel_chunk[channel_id]
        records = chunk.records
        if records:
            if log_time < chunk.start:
                chunk.start = log_time
            elif log_time > chunk.end:
                chunk.end = log_time
        else:
            chunk.start = chunk.end = log_time
        index = chunk.index.get(channel_id)
        if index is None:
            index = chunk.index[channel_id] = []
        index += (log_time, len(records))
        records += _MESSAGE.pack(OP_MESSAGE, _MESSAGE_FIXED + len(data), channel_id, sequence & 0xFFFFFFFF,
                                 log_time, publish_time)
        records += data
        self._counts[channel_id] += 1
        if len(records) >= self._chunk_size:
            self._write_chunk(chunk)

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        record = _record(OP_METADATA, _string(name) + _string_map(values))
        self._metadata_indexes.append(_record(OP_METADATA_INDEX, _U64.pack(self._offset)
                                              + _U64.pack(len(record)) + _string(name)))
        self._write(record)

    def _write_chunk(self, chunk: _OpenChunk) -> None:
        records = chunk.records
        if chunk.compressed:
            compression, data = "zstd", self._compressor.compress(records)
        else:
            compression, data = "", records
        chunk_offset = self._offset
        head = (_U64.pack(chunk.start) + _U64.pack(chunk.end) + _U64.pack(len(records))
                + _U32.pack(zlib.crc32(records)) + _string(compression) + _U64.pack(len(data)))
        self._write(_RECORD.pack(OP_CHUNK, len(head) + len(data)) + head)
        self._write(data)
        chunk_length = self._offset - chunk_offset
        index_start = self._offset
        index_offsets = []
        for channel_id, entries in chunk.index.items():
            index_offsets.append(_U16.pack(channel_id) + _U64.pack(self._offset))
            body = _u64_array(entries)
            self._write(_RECORD.pack(OP_MESSAGE_INDEX, 6 + len(body)) + _U16.pack(channel_id)
                        + _U32.pack(len(body)) + body)
        offsets = b"".join(index_offsets)
        self._chunk_indexes.append(_record(OP_CHUNK_INDEX, _U64.pack(chunk.start) + _U64.pack(chunk.end)
                                           + _U64.pack(chunk_offset) + _U64.pack(chunk_length)
                                           + _U32.pack(len(offsets)) + offsets
                                           + _U64.pack(self._offset - index_start) + _string(compression)
                                           + _U64.pack(len(data)) + _U64.pack(len(records))))
        self._start_time = chunk.start if self._start_time is None else min(self._start_time, chunk.start)
        self._end_time = max(self._end_time, chunk.end)
        chunk.records = bytearray()
        chunk.index = {}

    def flush(self) -> None:
        """Write the open chunks now (however small) and flush ``fh``: a process that dies after this leaves a
        file that every reader reads up to here."""
        for chunk in self._open:
            if chunk.records:
                self._write_chunk(chunk)
        self._fh.flush()

    def finish(self) -> None:
        """Write the open chunks, DataEnd and the summary (once); ``fh`` stays open."""
        if self._finished:
            return
        self._finished = True
        for chunk in self._open:
            if chunk.records:
                self._write_chunk(chunk)
        self._write(_record(OP_DATA_END, _U32.pack(0)))  # 0: no CRC of the data section
        summary_start = self._offset
        summary = bytearray()
        groups = []
        counts = b"".join(_U16.pack(c) + _U64.pack(n) for c, n in self._counts.items())
        statistics = _record(OP_STATISTICS, _U64.pack(sum(self._counts.values())) + _U16.pack(len(self._schemas))
                             + _U32.pack(len(self._channels)) + _U32.pack(0) + _U32.pack(len(self._metadata_indexes))
                             + _U32.pack(len(self._chunk_indexes)) + _U64.pack(self._start_time or 0)
                             + _U64.pack(self._end_time) + _U32.pack(len(counts)) + counts)
        for opcode, records in ((OP_SCHEMA, self._schemas), (OP_CHANNEL, self._channels),
                                (OP_STATISTICS, [statistics]), (OP_CHUNK_INDEX, self._chunk_indexes),
                                (OP_METADATA_INDEX, self._metadata_indexes)):
            if records:
                groups.append((opcode, summary_start + len(summary), sum(len(r) for r in records)))
                summary += b"".join(records)
        summary_offset_start = summary_start + len(summary)
        for opcode, start, length in groups:
            summary += _record(OP_SUMMARY_OFFSET, bytes([opcode]) + _U64.pack(start) + _U64.pack(length))
        footer_head = _RECORD.pack(OP_FOOTER, 20) + _U64.pack(summary_start) + _U64.pack(summary_offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self._write(bytes(summary))
        self._write(footer_head + _U32.pack(crc))
        self._write(MAGIC)
