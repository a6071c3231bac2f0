"""The start/stop handshake between the launcher and every process of a real-time run.

A process publishes ``Health(state=READY)`` on its health key about every 100 ms until the launcher's command
arrives on ``rtp/launcher/control``: ``{"command": "start", "t0_ns": ...}`` (CLOCK_MONOTONIC of the experiment's
t = 0) or ``{"command": "stop"}``. Shared by the emulated devices and the workstation (both may import rt).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable

from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import Health, ProcessState

CONTROL_KEY = keys.LAUNCHER_CONTROL
#: the launcher's heartbeat on the control key while a run goes on (10 Hz)
HEARTBEAT = {"command": "heartbeat"}


def parse_command(payload: bytes) -> dict:
    try:
        command = json.loads(payload)
    except (ValueError, UnicodeDecodeError):
        return {}
    return command if isinstance(command, dict) else {}


def wait_for_start(health_pub, control_sub, should_stop: Callable[[], bool] = lambda: False,
                   clock_ns: Callable[[], int] = time.monotonic_ns) -> int | None:
    """Announce READY until a start command gives t0_ns (returned), or a stop command / should_stop (None)."""
    seq = 0
    while not should_stop():
        health_pub.put(Health(seq=seq, sample_time_ns=clock_ns(), state=ProcessState.READY).encode())
        seq += 1
        deadline = time.monotonic() + 0.1
        while time.monotonic() < deadline:
            sample = control_sub.try_recv()
            if sample is None:
                time.sleep(0.005)
                continue
            command = parse_command(sample.payload.to_bytes())
            if command.get("command") == "start":
                return int(command["t0_ns"])
            if command.get("command") == "stop":
                return None
    return None


def poll_control(control_sub) -> tuple[bool, bool]:
    """(stop requested, heartbeat heard) from the commands waiting (consumes them)."""
    stop = heard = False
    while (sample := control_sub.try_recv()) is not None:
        command = parse_command(sample.payload.to_bytes()).get("command")
        stop = stop or command == "stop"
        heard = heard or command in ("heartbeat", "start")
    return stop, heard


def stop_requested(control_sub) -> bool:
    """True if a stop command is waiting (consumes the commands read)."""
    while (sample := control_sub.try_recv()) is not None:
        if parse_command(sample.payload.to_bytes()).get("command") == "stop":
            return True
    return False
