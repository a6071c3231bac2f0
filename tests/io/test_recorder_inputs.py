"""read_recording on files that are no recording of rtp, and on recordings cut short: anything that is not one
is a ``RecordingError`` (a ``UserError``: one line naming the file), refused by its ``stat`` before a read could
wait (a FIFO) or never end (a device); a file cut at any byte is read up to its last whole chunk, with
``Recording.truncated`` saying so."""

from __future__ import annotations

import json
import os
import random
from pathlib import Path

import pytest

from rt_pipeline.errors import RecordingError, UserError
from rt_pipeline.io.mcap_writer import McapWriter
from rt_pipeline.io.recorder import Recording, read_recording

CONFIG = {"experiment": {"id": "x"}, "source": "x.toml", "thesis": None}


def write_mcap(path: Path, metadata: dict[str, dict[str, str]], messages: int = 600, chunk_size: int = 2048) -> Path:
    """An MCAP file of JSON messages on two topics in many small chunks, the metadata first (as Recorder does)."""
    with path.open("wb") as fh:
        writer = McapWriter(fh, chunk_size=chunk_size)
        for name, values in metadata.items():
            writer.add_metadata(name, values)
        schema = writer.register_schema("rtp.Json", "jsonschema", b'{"type": "object"}')
        channels = [writer.register_channel(topic, "json", schema) for topic in ("rtp/a", "rtp/b")]
        for k in range(messages):
            t = 1_000_000 * (k + 1)
            writer.add_message(channels[k % 2], t, t, k // 2, json.dumps({"k": k, "pad": "x" * 20}).encode())
        writer.add_metadata("rtp.run", {"seed": "3"})
        writer.finish()
    return path


def recording(tmp_path: Path) -> Path:
    return write_mcap(tmp_path / "whole.mcap", {"rtp.config": {"json": json.dumps(CONFIG)}})


def refused(path: Path | str, *words: str) -> str:
    """read_recording(path), or its config (a file without one is refused when the config is asked for),
    raises RecordingError in one line naming the file."""
    with pytest.raises(RecordingError) as info:
        read_recording(path).config  # noqa: B018
    text = str(info.value)
    assert isinstance(info.value, UserError)
    assert "\n" not in text and str(path) in text, text
    for word in words:
        assert word in text, (word, text)
    return text


def test_a_whole_recording_is_not_truncated(tmp_path):
    rec = read_recording(recording(tmp_path))
    assert rec.complete and rec.truncated == ""
    assert [m["k"] for m in rec.topics["rtp/a"]] == list(range(0, 600, 2))
    assert rec.config == CONFIG and rec.run == {"seed": 3}


@pytest.mark.timeout(20)
def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path):
    fifo = tmp_path / "run.mcap"
    os.mkfifo(fifo)
    refused(fifo, "FIFO")


@pytest.mark.timeout(20)
@pytest.mark.parametrize("device", ["/dev/null", "/dev/zero"])
def test_a_device_is_refused_without_reading_it(device):
    refused(device, "character device")


@pytest.mark.parametrize(("name", "data", "words"), [
    ("empty", b"", ["empty"]),
    ("text", b"this is not a recording\n", ["not an MCAP file"]),
    ("binary", random.Random(1).randbytes(4096), ["not an MCAP file"]),
    ("magic cut", b"\x89MCAP", ["cut short"]),
    ("magic only", b"\x89MCAP0\r\n", ["rtp.config"]),
])
def test_a_file_that_is_no_mcap_is_refused(tmp_path, name, data, words):
    path = tmp_path / f"{name}.mcap"
    path.write_bytes(data)
    refused(path, *words)


def test_a_folder_and_a_missing_file_are_refused(tmp_path):
    refused(tmp_path, "folder")
    refused(tmp_path / "missing.mcap", "no such file")


@pytest.mark.parametrize(("metadata", "words"), [
    ({}, ["no rtp.config", "not a recording made by rtp"]),
    ({"rtp.config": {"json": "{"}}, ["not valid JSON"]),
    ({"rtp.config": {"json": "[" * 100_000}}, ["not valid JSON"]),
    ({"rtp.config": {"json": "[]"}}, ["list"]),
    ({"rtp.config": {"json": '{"experiment": 5}'}}, ["'experiment'", "not a table"]),
    ({"rtp.config": {}}, ["'json'"]),
], ids=["missing", "not JSON", "nested too deeply", "a list", "not tables", "no json entry"])
def test_an_mcap_without_a_usable_rtp_config_is_refused(tmp_path, metadata, words):
    refused(write_mcap(tmp_path / "other.mcap", metadata, messages=10), *words)


def test_rtp_run_that_is_not_json_is_a_recording_error(tmp_path):
    path = write_mcap(tmp_path / "run.mcap", {"rtp.config": {"json": json.dumps(CONFIG)}}, messages=4)
    rec = read_recording(path)
    rec.metadata["rtp.run"] = {"seed": "{"}
    with pytest.raises(RecordingError, match=r"rtp\.run 'seed'"):
        rec.run  # noqa: B018


def test_a_recording_cut_at_any_byte_is_read_up_to_the_cut(tmp_path):
    whole_path = recording(tmp_path)
    whole = read_recording(whole_path)
    data = whole_path.read_bytes()
    cut = tmp_path / "cut.mcap"
    outcomes = {"refused": 0, "read": 0}
    for offset in sorted({*range(0, 200, 13), *range(200, len(data), max(1, len(data) // 50)), len(data) - 1}):
        cut.write_bytes(data[:offset])
        try:
            rec = read_recording(cut)
            rec.config  # noqa: B018
        except RecordingError as exc:  # cut before the config: nothing to read
            assert "\n" not in str(exc) and str(cut) in str(exc)
            outcomes["refused"] += 1
            continue
        outcomes["read"] += 1
        assert isinstance(rec, Recording) and not rec.complete
        assert rec.truncated.startswith("cut short") and "\n" not in rec.truncated, rec.truncated
        assert rec.config == CONFIG
        for topic, messages in rec.topics.items():  # a prefix of each topic, nothing made up
            assert messages == whole.topics[topic][: len(messages)], (offset, topic)
    assert outcomes["refused"] > 0 and outcomes["read"] > 40, outcomes
    cut.write_bytes(data[: len(data) // 2])
    assert 0 < sum(map(len, read_recording(cut).topics.values())) < 600  # the chunks before the cut
