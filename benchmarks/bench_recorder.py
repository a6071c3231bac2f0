"""Benchmark of the recorder: the CPU its writer spends on one lockstep run's messages, against the ``mcap``
library's own ``Writer`` given the same channels and payloads.

    .venv/bin/python benchmarks/bench_recorder.py [--set exp2_set1] [--repeat 3] [--json PATH]

The messages are those of ``rtp run SET --mode lockstep`` (seed 0), taken off the bus as the run publishes them.
Timed, in this process, one after the other: ``Recorder.add`` for every message, then ``close`` (what the
writer process does during and after a run), split into frames and the rest; and the baseline, the library's
``Writer`` (zstd, 4 MB chunks) with the records ``Recorder`` made. Writing to a temporary file. Goal: the
writer's CPU well under the run's own (about 2 s for a 9 s set), since the two share the machine's two cores.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import ClassVar

from mcap.writer import CompressionType, Writer

import rt_pipeline.launch.lockstep as launch
from rt_pipeline.experiment.config import list_experiments, load_config
from rt_pipeline.io import recorder as recorder_module
from rt_pipeline.io.recorder import FRAME_TOPIC, Recorder
from rt_pipeline.launch.lockstep import prepare_lockstep, run_lockstep
from rt_pipeline.wire.messages import robot_states_in


class _Capture:
    """Stands in for ``RecorderProcess`` during the run: keeps every (key, bytes, log time) handed to it."""

    messages: ClassVar[list[tuple[str, bytes, int]]] = []

    def __init__(self, *args, **kwargs) -> None:
        _Capture.messages = []

    def add(self, key: str, data: bytes, log_time_ns: int) -> None:
        _Capture.messages.append((key, bytes(data), log_time_ns))

    def add_metadata(self, name: str, values: dict) -> None:
        pass

    def close(self) -> None:
        pass


def run_messages(name: str) -> list[tuple[str, bytes, int]]:
    cfg = load_config(name)
    prepare_lockstep(cfg)
    real = launch.RecorderProcess
    launch.RecorderProcess = _Capture
    try:
        run_lockstep(cfg, seed=0, recording=Path(tempfile.gettempdir()) / "unused.mcap")
    finally:
        launch.RecorderProcess = real
    return _Capture.messages


def time_recorder(messages, path: Path) -> float:
    start = time.process_time()
    rec = Recorder(path, {"bench": True})
    for key, data, t in messages:
        rec.add(key, data, t)
    rec.close()
    return time.process_time() - start


class _LibraryWriter:
    """The library's ``Writer`` behind the calls ``Recorder`` makes of its writer (records as Recorder builds them)."""

    def __init__(self, fh) -> None:
        self._w = Writer(fh, compression=CompressionType.ZSTD, chunk_size=4 << 20)
        self._w.start(profile="", library="rt_pipeline")

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        return self._w.register_schema(name, encoding, data)

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, compressed: bool = True) -> int:
        return self._w.register_channel(topic, message_encoding, schema_id)

    def add_message(self, channel_id: int, log_time: int, publish_time: int, sequence: int, data) -> None:
        self._w.add_message(channel_id, log_time=log_time, data=bytes(data), publish_time=publish_time,
                            sequence=sequence)

    def add_metadata(self, name: str, values: dict) -> None:
        self._w.add_metadata(name, values)

    def finish(self) -> None:
        self._w.finish()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--set", default="exp2_set1", choices=list_experiments())
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")
    messages = run_messages(args.set)
    frames = [m for m in messages if m[0] == FRAME_TOPIC]
    rest = [m for m in messages if m[0] != FRAME_TOPIC]
    samples = sum(robot_states_in(d) or 1 for _, d, _ in messages)  # a batch of 1 kHz samples is one payload
    print(f"{args.set}: {len(messages)} payloads holding {samples} messages ({len(frames)} frames, "
          f"{sum(len(m[1]) for m in messages) / 1e6:.1f} MB); CPU seconds, median of {args.repeat}")
    results = {}
    with tempfile.TemporaryDirectory(prefix="rtp-bench-recorder-") as tmp:
        path = Path(tmp) / "bench.mcap"
        results["all"] = statistics.median(time_recorder(messages, path) for _ in range(args.repeat))
        results["file_mb"] = path.stat().st_size / 1e6  # the whole run's file, as just written
        for label, subset in (("frames", frames), ("rest", rest)):
            results[label] = statistics.median(time_recorder(subset, path) for _ in range(args.repeat))
        real = recorder_module.McapWriter
        recorder_module.McapWriter = _LibraryWriter
        try:
            results["library_writer_all"] = statistics.median(
                time_recorder(messages, path) for _ in range(args.repeat))
            results["library_writer_file_mb"] = path.stat().st_size / 1e6
        finally:
            recorder_module.McapWriter = real
    print(f"  Recorder (this project's writer): {results['all']:.2f} s "
          f"(frames {results['frames']:.2f} s, the rest {results['rest']:.2f} s), {results['file_mb']:.1f} MB")
    print(f"  the same records through mcap's Writer: {results['library_writer_all']:.2f} s, "
          f"{results['library_writer_file_mb']:.1f} MB")
    if args.json is not None:
        args.json.write_text(json.dumps({"set": args.set, "payloads": len(messages), "messages": samples,
                                              **results}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
