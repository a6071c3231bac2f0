"""The sender check of docs/HARDWARE.md, as a lab runs it: a pty pair stands in for the cable, the example
sender (examples/velocity_sender.py, written from docs/WIRE.md, nothing of this project) on one end and
``python -m rt_pipeline.io.serial_link monitor`` on the other; every process started and ended by its PID."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from child_process import end_by_pid

ROOT = Path(__file__).resolve().parents[2]


def start(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


@pytest.mark.timeout(90)
def test_the_example_sender_checked_with_the_monitor(tmp_path: Path) -> None:
    cable = start(["-m", "rt_pipeline.io.serial_link", "pty-pair", "--link-a", str(tmp_path / "robot"),
                   "--link-b", str(tmp_path / "workstation")])
    monitor = sender = None
    try:
        ends = json.loads(cable.stdout.readline())
        monitor = start(["-m", "rt_pipeline.io.serial_link", "monitor", ends["b"], "--count", "30",
                         "--timeout-s", "20"])
        sender = start(["examples/velocity_sender.py", "--port", ends["a"], "--twist", "0.01", "0", "-0.02", "0",
                        "0", "0.05", "--count", "40"])
        out, _ = monitor.communicate(timeout=60)
        assert monitor.returncode == 0, out
    finally:
        for proc in (sender, monitor, cable):
            if proc is not None:
                end_by_pid(proc)
    lines = out.strip().splitlines()
    counters = json.loads(lines[-1])
    assert counters["samples"] == counters["frames_ok"] == 30
    assert counters["crc_errors"] == counters["framing_errors"] == counters["sequence_gaps"] == 0
    assert len(lines) == 31 and all("v_c +0.010000 +0.000000 -0.020000 m/s" in line for line in lines[:30])


@pytest.mark.timeout(60)
def test_the_monitor_says_so_when_nothing_arrives(tmp_path: Path) -> None:
    cable = start(["-m", "rt_pipeline.io.serial_link", "pty-pair"])
    try:
        ends = json.loads(cable.stdout.readline())
        monitor = start(["-m", "rt_pipeline.io.serial_link", "monitor", ends["b"], "--timeout-s", "1"])
        out, _ = monitor.communicate(timeout=30)
    finally:
        end_by_pid(cable)
    assert monitor.returncode == 1 and json.loads(out.strip().splitlines()[-1])["samples"] == 0


@pytest.mark.timeout(90)
def test_the_monitor_applies_the_workstations_limits(tmp_path: Path) -> None:
    """3 m/s is beyond link.max_speed_mps (2 m/s): the workstation would drop it, so the monitor says so."""
    cable = start(["-m", "rt_pipeline.io.serial_link", "pty-pair"])
    monitor = sender = None
    try:
        ends = json.loads(cable.stdout.readline())
        monitor = start(["-m", "rt_pipeline.io.serial_link", "monitor", ends["b"], "--timeout-s", "2", "--quiet"])
        sender = start(["examples/velocity_sender.py", "--port", ends["a"], "--twist", "3", "0", "0", "0", "0", "0",
                        "--count", "10"])
        out, _ = monitor.communicate(timeout=60)
    finally:
        for proc in (sender, monitor, cable):
            if proc is not None:
                end_by_pid(proc)
    counters = json.loads(out.strip().splitlines()[-1])
    # (frames sent before the monitor had opened its port are flushed by the open: not all 10 reach it)
    assert monitor.returncode == 1 and counters["samples"] == 0 and counters["out_of_range"] >= 3
