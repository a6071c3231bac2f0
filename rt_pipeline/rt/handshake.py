"""The start/stop handshake between the launcher and every process of a real-time run.

A process publishes ``Health(state=READY)`` on its health key about every 100 ms until the launcher's command
arrives on ``rtp/launcher/control``: ``{"command": "start", "t0_ns": ...}`` (CLOCK_MONOTONIC of the experiment's
t = 0) or ``{"command": "stop"}``. Shared by the emulated devices and the workstation (both may import rt).

Commands are signed with the run's control key (32 random bytes the launcher makes for each run, handed to the
processes it starts in ``CONTROL_KEY_ENV`` and written to RUN_DIR/control.key, mode 0600, for a device started
by hand): the launcher adds ``"n"`` (0, 1, 2 ... in the order sent) and ``"mac"``, the hex HMAC-SHA256 under
the key of the command's JSON without ``"mac"``, keys sorted, separators ``,`` and ``:`` (``canonical``). A
``ControlChannel`` with the key passes on only commands whose MAC is right and whose ``n`` is above the last
one taken (a replay is refused) and counts the rest (``refused``); without a key it passes every command.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import Health, ProcessState

CONTROL_KEY = keys.LAUNCHER_CONTROL
#: the launcher's heartbeat on the control key while a run goes on (10 Hz)
HEARTBEAT = {"command": "heartbeat"}
#: the environment variable in which the launcher hands its processes the run's control key (hex)
CONTROL_KEY_ENV = "RTP_CONTROL_KEY"
#: the control key's file in the run's folder (hex, mode 0600): for a device started by hand
CONTROL_KEY_FILE = "control.key"


def canonical(command: dict) -> bytes:
    """The bytes a command's MAC is computed over: its JSON without "mac", keys sorted, no spaces."""
    return json.dumps({k: v for k, v in command.items() if k != "mac"}, sort_keys=True,
                      separators=(",", ":")).encode()


def command_mac(key: bytes, command: dict) -> str:
    return hmac.new(key, canonical(command), hashlib.sha256).hexdigest()


class CommandSigner:
    """The launcher's side: ``encode(command)`` numbers and signs a command (module docstring)."""

    def __init__(self, key: bytes) -> None:
        self.key = key
        self.n = 0

    def encode(self, command: dict) -> bytes:
        body = dict(command, n=self.n)
        self.n += 1
        return json.dumps(body | {"mac": command_mac(self.key, body)}).encode()


def control_key(path: str | None = None) -> bytes | None:
    """The run's control key: from the file ``path`` (hex) when given, else from ``CONTROL_KEY_ENV``; None when
    neither is there (the process then takes every command). ``ValueError`` for a key that is not hex."""
    text = Path(path).read_text().strip() if path else os.environ.get(CONTROL_KEY_ENV, "")
    return bytes.fromhex(text) if text else None


class ControlChannel:
    """A subscription to the control key that passes on (``try_recv``) only the launcher's commands: with
    ``key``, those signed with it and numbered above the last one passed; the others are counted in
    ``refused`` and dropped. Without a key every command passes (a process started by hand without one)."""

    def __init__(self, subscriber, key: bytes | None) -> None:
        self.subscriber = subscriber
        self.key = key
        self.refused = 0
        self._last_n = -1

    def try_recv(self):
        while (sample := self.subscriber.try_recv()) is not None:
            if self.key is None or self._genuine(sample.payload.to_bytes()):
                return sample
            self.refused += 1
        return None

    def _genuine(self, payload: bytes) -> bool:
        command = parse_command(payload)
        mac, n = command.get("mac"), command.get("n")
        if not isinstance(mac, str) or not isinstance(n, int) or n <= self._last_n:
            return False
        if not hmac.compare_digest(mac, command_mac(self.key, command)):
            return False
        self._last_n = n
        return True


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
