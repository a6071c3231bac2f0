"""Ending a child process a test started, by its PID: SIGTERM, then SIGKILL if it has not gone in 5 s."""

from __future__ import annotations

import os
import signal
import subprocess


def end_by_pid(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    if proc.poll() is not None:
        return
    os.kill(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=grace_s)
