"""benchmarks/bench_recorder.py: it records a run's messages with this project's writer and with the library's."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_recorder_benchmark_times_both_writers_on_a_runs_messages(tmp_path: Path) -> None:
    out = tmp_path / "recorder.json"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_recorder.py"), "--set", "exp2_set2",
                           "--repeat", "1", "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(out.read_text())
    assert report["set"] == "exp2_set2" and report["messages"] > 30_000  # 1 kHz streams of a 9 s simulation
    assert 0 < report["frames"] < report["all"] and 0 < report["rest"] < report["all"]
    assert report["library_writer_all"] > 0 and report["file_mb"] > 10 and report["library_writer_file_mb"] > 10
    assert "mcap's Writer" in proc.stdout
    assert not list(Path(tempfile.gettempdir()).glob("rtp-bench-recorder-*"))
