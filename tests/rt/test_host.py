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


_NICE_PROBE = """
import os, subprocess, sys, threading
from rt_pipeline.rt.host import NiceRequest
if len(sys.argv) > 1:
    os.setuid(65534)  # nobody: no privilege to lower a nice value
def nices():  # of the threads there are: a joined thread may still be leaving /proc/self/task
    out = set()
    for t in os.listdir("/proc/self/task"):
        try:
            out.add(os.getpriority(os.PRIO_PROCESS, int(t)))
        except ProcessLookupError:
            pass
    return sorted(out)
before = threading.Event(); done = threading.Event()
started = threading.Thread(target=lambda: (before.set(), done.wait()), daemon=True)
started.start(); before.wait()
with NiceRequest(-5) as request:
    values = nices()
    child = subprocess.run(["cut", "-d", " ", "-f", "19", "/proc/self/stat"], capture_output=True,
                           text=True).stdout.strip()  # field 19: the nice value cut inherited
    print(request.active, values, child, repr(request.note))
done.set(); started.join()
print(nices())
"""


@pytest.mark.skipif(os.geteuid() != 0, reason="lowering a nice value needs root")
def test_a_nice_request_covers_every_thread_and_child_and_is_undone_on_close():
    out = subprocess.run([sys.executable, "-c", _NICE_PROBE], capture_output=True, text=True, timeout=60,
                         check=True).stdout.splitlines()
    assert out == ["True [-5] -5 ''", "[0]"]


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to drop to an unprivileged user")
def test_a_nice_request_without_privilege_changes_nothing_and_says_so_in_one_line():
    out = subprocess.run([sys.executable, "-c", _NICE_PROBE, "unprivileged"], capture_output=True, text=True,
                         timeout=60, check=True).stdout.splitlines()
    active, values, child, note = out[0].split(" ", 3)
    assert (active, values, child) == ("False", "[0]", "0")
    assert "realtime.nice" in note and "\\n" not in note
    assert out[1] == "[0]"


def test_nice_zero_is_no_request():
    from rt_pipeline.rt.host import NiceRequest

    request = NiceRequest(0)
    assert not request.active and not request.note
