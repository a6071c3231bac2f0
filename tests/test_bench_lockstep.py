"""benchmarks/bench_lockstep.py: it times the sets asked for, as rtp run does, and says whether each meets 3x."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_lockstep_benchmark_times_each_set_and_reports_the_goal(tmp_path: Path) -> None:
    out = tmp_path / "lockstep.json"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_lockstep.py"), "--sets", "exp2_set2",
                           "--repeat", "1", "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(out.read_text())
    assert report["host_probe_us"] > 0 and report["record"] is True
    (result,) = report["results"]
    assert result["set"] == "exp2_set2" and result["duration_s"] == 7.0 and len(result["runs_s"]) == 1
    assert result["speed"] == result["duration_s"] / result["median_s"] > 0
    assert result["goal_met"] == (result["speed"] >= 3.0)
    assert "exp2_set2" in proc.stdout and ("met" in proc.stdout or "MISSED" in proc.stdout)
    assert not list(Path(tempfile.gettempdir()).glob("rtp-bench-lockstep-*"))  # its recordings are removed


def test_lockstep_benchmark_names_an_unknown_set() -> None:
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_lockstep.py"), "--sets", "exp9_set9"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "exp9_set9" in proc.stderr and "exp1_set1" in proc.stderr
