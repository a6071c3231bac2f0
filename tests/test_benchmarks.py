"""The benchmark scripts run and report what they say: bench_lockstep.py times the sets asked for, as rtp run
does, and says whether each meets 3x; bench_recorder.py times a run's messages through both MCAP writers;
bias_breakdown.py splits each estimator's error into bias and noise and into the x error's two parts."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_benchmark(script: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args], capture_output=True,
                          text=True, timeout=timeout)


def test_lockstep_benchmark_times_each_set_and_reports_the_goal(tmp_path: Path) -> None:
    out = tmp_path / "lockstep.json"
    proc = run_benchmark("bench_lockstep.py", "--sets", "exp2_set2", "--repeat", "1", "--json", str(out))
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
    proc = run_benchmark("bench_lockstep.py", "--sets", "exp9_set9", timeout=120)
    assert proc.returncode == 2 and "exp9_set9" in proc.stderr and "exp1_set1" in proc.stderr


def test_recorder_benchmark_times_both_writers_on_a_runs_messages(tmp_path: Path) -> None:
    out = tmp_path / "recorder.json"
    proc = run_benchmark("bench_recorder.py", "--set", "exp2_set2", "--repeat", "1", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    report = json.loads(out.read_text())
    assert report["set"] == "exp2_set2" and report["messages"] > 30_000  # 1 kHz streams of a 9 s simulation
    assert report["frames"] > 0 and report["rest"] > 0 and report["all"] > 0  # CPU seconds (timing: not judged)
    assert report["library_writer_all"] > 0 and report["file_mb"] > 10 and report["library_writer_file_mb"] > 10
    assert "mcap's Writer" in proc.stdout
    assert not list(Path(tempfile.gettempdir()).glob("rtp-bench-recorder-*"))


def test_bias_breakdown_splits_each_estimators_error(tmp_path: Path) -> None:
    out = tmp_path / "bias.json"
    proc = run_benchmark("bias_breakdown.py", "--set", "exp2_set2", "--duration", "4", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    report = json.loads(out.read_text())
    assert report["set"] == "exp2_set2" and report["seed"] == 1 and set(report["estimators"]) == {"riccati", "ekf"}
    for runs in report["estimators"].values():
        assert set(runs) == {"as run", "exact pixels", "true twist"}
        for b in runs.values():
            assert all(r >= abs(m) - 1e-9 for r, m in zip(b["rms_mm"], b["mean_mm"], strict=True))
            # the x error is the sum of its two parts: its RMS is at most the sum of theirs
            assert b["rms_mm"][0] <= b["x_from_depth_mm"] + b["x_rest_mm"] + 1e-9
    assert "riccati  as run" in proc.stdout
