"""Child processes a test starts: ended by their PID (SIGTERM, then SIGKILL if not gone in 5 s), and ``Proc``, a
Python module run as a child whose output lines are collected."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def end_by_pid(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    if proc.poll() is not None:
        return
    os.kill(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=grace_s)


class Proc:
    """``python -m ARGS`` as a child (after ``prefix``, e.g. ``ip netns exec NS``), its stdout and stderr lines
    collected by a thread and written to ``log``; ended by its PID."""

    def __init__(self, args: list[str], log: Path, prefix: Sequence[str] = ()) -> None:
        self.lines: list[str] = []
        self.log = log
        self.popen = subprocess.Popen([*prefix, sys.executable, "-m", *args], cwd=ROOT, stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, text=True)
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        with self.log.open("w") as fh:
            for line in self.popen.stdout:
                self.lines.append(line.rstrip("\n"))
                fh.write(line)

    def wait_line(self, text: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in self.lines:
                if text in line:
                    return line
            if self.popen.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"no line with {text!r}: {self.lines[-20:]}")

    def wait(self, timeout_s: float) -> int:
        code = self.popen.wait(timeout=timeout_s)
        self._thread.join(timeout=5)
        return code

    def end(self) -> None:
        end_by_pid(self.popen)
