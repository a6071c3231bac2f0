"""``rtp node ROLE``: one emulated device on this host, joining a run that another host's ``rtp run`` hosts.

The lab's computers as separate hosts: the host of the run starts it with ``rtp run CONFIG --listen
tcp/ADDRESS:PORT --remote puma,two_link``; each other host runs ``rtp node ROLE --connect tcp/ADDRESS:PORT
--zenoh-config ROLE.json5`` (the role's file of the run's secured bus, docs/SECURITY.md). The node takes the
run's resolved config and seed from the launcher (``rtp/launcher/config``, put twice a second while the
launcher waits for its processes) or from a CONFIG of its own, writes it to OUT/<role>_config.json, measures
its host's clock offset to the launcher's (``estimate_clock_offset``; with the launcher's config only), and runs
the device's module (``devices.<role>``'s default, the emulator) as its child, by PID, with the arguments the
launcher gives the devices it starts and the offset (``--clock-offset-ns``). The child reports READY, the
launcher starts the run, and the launcher's stop ends it; the node returns the child's exit status.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from rt_pipeline.errors import LaunchError, UserError
from rt_pipeline.experiment.config import DevicesConfig, load_config
from rt_pipeline.io.bus import Bus, BusConfig, free_tcp_port
from rt_pipeline.io.files import write_private
from rt_pipeline.io.recorder import RecorderProcess
from rt_pipeline.launch.devices import DEVICE_ORDER
from rt_pipeline.rt.host import NiceRequest
from rt_pipeline.rt.zenoh_config import load_zenoh_file, open_error
from rt_pipeline.wire import keys

#: how long a node waits for the launcher's config, by default
CONFIG_TIMEOUT_S = 60.0
#: clock pings a node sends to estimate its host's offset to the run's clock
CLOCK_PINGS = 64


@dataclass(frozen=True)
class ClockOffset:
    """The run's clock less this host's CLOCK_MONOTONIC (``offset_ns``), from the ping of lowest round trip;
    the true offset lies within ``uncertainty_ns`` (half that round trip) of it."""

    offset_ns: int
    uncertainty_ns: int
    round_trip_min_ns: int
    pings: int

    def text(self) -> str:
        return (f"{self.offset_ns / 1e9:+.6f} s +- {self.uncertainty_ns / 1e3:.0f} us (lowest round trip of "
                f"{self.pings}: {self.round_trip_min_ns / 1e3:.0f} us)")


def estimate_clock_offset(bus: Bus, role: str, pings: int = CLOCK_PINGS, timeout_s: float = 2.0) -> ClockOffset:
    """Timed request and reply with the run's launcher: ping k carries (k, this host's clock t1), the echo adds
    the launcher's clock t2 at its arrival, and its arrival here is t3. Over the pings, the one of lowest round
    trip t3 - t1 gives offset = t2 - (t1 + t3) / 2, exact when both ways take equally long and at most half the
    round trip off in any case. ``LaunchError`` when no echo comes."""
    echoes = bus.subscribe_fifo(keys.LAUNCHER_CLOCK, 256)
    ping = bus.publisher(keys.key(role, "clock_ping"))
    if not bus.wait_matched(ping, timeout_s):
        raise LaunchError(f"the run's launcher does not listen for clock pings ({keys.ALL_CLOCK_PINGS})")
    tag = role.encode()
    best: tuple[int, int] | None = None  # (round trip, offset)
    taken = 0
    for k in range(pings):
        t1 = time.monotonic_ns()
        ping.put(tag + k.to_bytes(4, "little") + t1.to_bytes(8, "little"))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            sample = echoes.try_recv()
            if sample is None:
                time.sleep(0.0001)
                continue
            t3 = time.monotonic_ns()
            echo = sample.payload.to_bytes()
            if echo[:len(tag)] != tag or int.from_bytes(echo[len(tag):len(tag) + 4], "little") != k:
                continue  # another host's, or an earlier ping's late echo
            t2 = int.from_bytes(echo[-8:], "little")
            if best is None or t3 - t1 < best[0]:
                best = (t3 - t1, t2 - (t1 + t3) // 2)
            taken += 1
            break
        time.sleep(0.005)
    if best is None:
        raise LaunchError(f"no echo of {pings} clock pings from the run's launcher within {timeout_s:g} s each")
    return ClockOffset(best[1], best[0] // 2, best[0], taken)


def fetch_run_config(connect: tuple[str, ...], zenoh_config: str | None, role: str,
                     timeout_s: float = CONFIG_TIMEOUT_S) -> tuple[dict, int, ClockOffset]:
    """The resolved config and seed the run's launcher puts on ``rtp/launcher/config``, and this host's clock
    offset to the launcher's (``estimate_clock_offset``, also put on ``rtp/<role>/clock`` for the run's facts);
    ``LaunchError`` when no config comes within ``timeout_s``, ``UserError`` when the bus refuses this session."""
    try:
        bus = Bus(BusConfig(connect=connect, zenoh_config_file=zenoh_config))
    except Exception as exc:  # zenoh.ZError: a wrong password, no router at the endpoint; ConfigError: the file
        raise UserError(open_error(connect, exc)) from None
    try:
        sub = bus.subscribe_latest(keys.LAUNCHER_CONFIG)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is not None:
                message = json.loads(sample.payload.to_bytes())
                offset = estimate_clock_offset(bus, role)
                report = bus.publisher(keys.key(role, "clock"))
                report.put(json.dumps(dataclasses.asdict(offset)))
                time.sleep(0.05)  # let it leave before the session closes
                return message["config"], int(message["seed"]), offset
            time.sleep(0.02)
    finally:
        bus.close()
    raise LaunchError(f"no run's launcher at {', '.join(connect)} put its config ({keys.LAUNCHER_CONFIG}) within "
                      f"{timeout_s:g} s: is `rtp run ... --remote` running there, waiting for its devices?")


def device_command(role: str, config_file: Path, connect: tuple[str, ...], seed: int, zenoh_config: str | None,
                   serial: str | None, control_key: str | None, clock_offset_ns: int = 0) -> list[str]:
    """The device's command line, as the launcher would give it (``hw_emulators.devices.<role>``)."""
    if role not in DEVICE_ORDER:
        raise UserError(f"rtp node: {role!r} is not a device of the lab (allowed: {', '.join(DEVICE_ORDER)})")
    if role == "puma" and not serial:
        raise UserError("rtp node puma: --serial URL is needed (the PUMA's end of the velocity link)")
    if role != "puma" and serial:
        raise UserError(f"rtp node {role}: --serial is the PUMA's alone")
    cmd = [sys.executable, "-m", getattr(DevicesConfig(), role), "--config", str(config_file), "--seed", str(seed)]
    if clock_offset_ns:
        cmd += ["--clock-offset-ns", str(clock_offset_ns)]
    for endpoint in connect:
        cmd += ["--connect", endpoint]
    for flag, value in (("--zenoh-config", zenoh_config), ("--serial", serial), ("--control-key", control_key)):
        if value:
            cmd += [flag, value]
    return cmd


class LocalLog:
    """This host's share of the run: a zenoh router on its loopback, linked to the run's router as ``role`` with
    the role's file, that the device joins as a client (with the same user and password, checked here against a
    dictionary of that one login); and a recording of every stream of the device, taken at this router. zenoh
    forwards to the run's host only what is subscribed there (``rt_pipeline.launch.realtime.REMOTE_STREAMS``),
    so the device's 1 kHz state stays on this host, in OUT/<id>_<role>.mcap; ``rtp report`` merges it."""

    def __init__(self, role: str, role_file: str, connect: tuple[str, ...], out_dir: Path, config: dict,
                 facts: dict, clock_offset_ns: int) -> None:
        auth = load_zenoh_file(role_file)
        user, password = (json.loads(auth.get_json(f"transport/auth/usrpwd/{k}")) for k in ("user", "password"))
        dictionary = out_dir / f"{role}_local_login.txt"
        write_private(dictionary, f"{user}:{password}\n")
        self.endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        settings = (("mode", '"router"'), ("listen/endpoints", json.dumps([self.endpoint])),
                    ("connect/endpoints", json.dumps(list(connect))),
                    ("transport/auth/usrpwd/dictionary_file", json.dumps(str(dictionary.resolve()))))
        try:
            self.bus = Bus(BusConfig(zenoh_config_file=role_file, extra=settings))
        except Exception as exc:  # zenoh.ZError: the run's router refused or is gone
            raise UserError(open_error(connect, exc)) from None
        self.path = out_dir / f"{config['experiment']['id']}_{role}.mcap"
        self.recorder = RecorderProcess(self.path, config, run=facts)
        self._offset = clock_offset_ns
        self._streams = self.bus.subscribe_fifo(f"{keys.PREFIX}/{role}/**", 1 << 16)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._record, name="local-log", daemon=True)
        self._thread.start()

    def _take(self) -> int:
        taken = 0
        while (sample := self._streams.try_recv()) is not None:  # log times on the run's time base
            self.recorder.add(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic_ns() + self._offset)
            taken += 1
        return taken

    def _record(self) -> None:
        with contextlib.suppress(RuntimeError):  # the writer has gone: close() says why
            while not self._stop.is_set():
                if not self._take():
                    self.recorder.flush()
                    time.sleep(0.005)
            self._take()

    def close(self) -> str:
        """End the recording (metadata included) and the router; "" or why the writer stopped."""
        time.sleep(0.1)  # the device's last messages
        self._stop.set()
        self._thread.join(timeout=5.0)
        failure = self.recorder.failure
        self.recorder.close()
        self.bus.close()
        return failure


def run_node(role: str, connect: tuple[str, ...], out_dir: Path, config: str | None = None, seed: int = 0,
             zenoh_config: str | None = None, serial: str | None = None, control_key: str | None = None,
             timeout_s: float = CONFIG_TIMEOUT_S) -> int:
    """Fetch (or load) the run's config, run the device as a child until it ends; its exit status. With the
    run's config and a role file, the device joins through this host's ``LocalLog``."""
    offset = None
    if config is not None:
        resolved, seed = load_config(config).to_dict(), seed
    else:
        print(f"rtp node {role}: waiting for the run's config at {', '.join(connect)}", file=sys.stderr, flush=True)
        resolved, seed, offset = fetch_run_config(connect, zenoh_config, role, timeout_s)
        print(f"rtp node {role}: the run's clock less this host's: {offset.text()}", file=sys.stderr, flush=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    config_file = out_dir / f"{role}_config.json"
    config_file.write_text(json.dumps(resolved))
    weight = NiceRequest(int(resolved.get("realtime", {}).get("nice", 0)))  # the device and this host's log
    if weight.note:
        print(f"rtp node {role}: {weight.note}", file=sys.stderr, flush=True)
    log = None
    if offset is not None and zenoh_config:
        facts = {"mode": "node", "role": role, "seed": seed, "hub": ", ".join(connect),
                 "clock": dataclasses.asdict(offset)}
        log = LocalLog(role, zenoh_config, connect, out_dir, resolved, facts, offset.offset_ns)
        print(f"rtp node {role}: this host's log {log.path} (merge: rtp report RUN.mcap {log.path.name} ...)",
              file=sys.stderr, flush=True)
    joins = (log.endpoint,) if log is not None else connect
    cmd = device_command(role, config_file, joins, seed, zenoh_config, serial, control_key,
                         offset.offset_ns if offset is not None else 0)
    print(f"rtp node {role}: run {resolved['experiment']['id']}, seed {seed}; config {config_file}",
          file=sys.stderr, flush=True)
    child = subprocess.Popen(cmd)
    # Ctrl-C reaches the child through the terminal's process group; a SIGTERM to the node is passed on
    previous = signal.signal(signal.SIGTERM, lambda *_: child.terminate())
    try:
        while True:
            try:
                code = child.wait()
                break
            except KeyboardInterrupt:
                continue  # the child has it too, and stops within its loop's period
    finally:
        signal.signal(signal.SIGTERM, previous)
        if child.poll() is None:
            child.kill()
            child.wait()
        failure = log.close() if log is not None else ""
        weight.close()
    if failure:
        print(f"rtp node {role}: this host's log was cut short: {failure}", file=sys.stderr, flush=True)
        return code or 1
    return code
