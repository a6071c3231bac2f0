"""The real-time set-up of a process: the PM QoS CPU latency request is held while open and withdrawn on close,
and what cannot be done is said in one line naming the file and the config key."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from rt_pipeline.rt.host import CPU_DMA_LATENCY, CpuLatencyRequest, current_cpu_latency_us

needs_root = pytest.mark.skipif(os.geteuid() != 0 or not os.path.exists(CPU_DMA_LATENCY),
                                reason="the PM QoS device needs root")


@needs_root
def test_a_held_request_sets_the_machine_latency_and_closing_withdraws_it():
    with CpuLatencyRequest(7) as request:
        assert request.active and not request.note
        assert current_cpu_latency_us() <= 7
    assert not request.active
    with CpuLatencyRequest(0):
        assert current_cpu_latency_us() == 0


def test_a_request_that_cannot_be_made_says_so_in_one_line(tmp_path):
    missing = tmp_path / "no_such_device"
    request = CpuLatencyRequest(0, path=str(missing))
    assert not request.active
    assert str(missing) in request.note and "realtime.cpu_latency_us" in request.note and "\n" not in request.note
    request.close()
    off = CpuLatencyRequest(-1)
    assert not off.active and off.note == ""


def test_lock_memory_locks_the_process_or_says_why_not():
    code = ("from rt_pipeline.rt.host import lock_memory; notes = lock_memory(); print(notes);"
            "print([l for l in open('/proc/self/status') if l.startswith('VmLck')][0])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60).stdout
    notes, locked = out.splitlines()[:2]
    locked_kb = int(locked.split()[1])
    if notes == "[]":
        assert locked_kb > 10_000  # the interpreter and numpy, at least
    else:
        assert "realtime.lock_memory" in notes and locked_kb == 0
