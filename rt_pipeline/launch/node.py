"""``rtp node ROLE``: one emulated device on this host, joining a run that another host's ``rtp run`` hosts.

The lab's computers as separate hosts: the host of the run starts it with ``rtp run CONFIG --listen
tcp/ADDRESS:PORT --remote puma,two_link``; each other host runs ``rtp node ROLE --connect tcp/ADDRESS:PORT
--zenoh-config ROLE.json5`` (the role's file of the run's secured bus, docs/SECURITY.md). The node takes the
run's resolved config and seed from the launcher (``rtp/launcher/config``, put twice a second while the
launcher waits for its processes) or from a CONFIG of its own, writes it to OUT/<role>_config.json, and runs
the device's module (``devices.<role>``'s default, the emulator) as its child, by PID, with the same
arguments the launcher gives the devices it starts. The child reports READY, the launcher starts the run,
and the launcher's stop ends it; the node returns the child's exit status.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from rt_pipeline.errors import LaunchError, UserError
from rt_pipeline.experiment.config import DevicesConfig, load_config
from rt_pipeline.io.bus import Bus, BusConfig
from rt_pipeline.launch.devices import DEVICE_ORDER
from rt_pipeline.rt.zenoh_config import open_error
from rt_pipeline.wire import keys

#: how long a node waits for the launcher's config, by default
CONFIG_TIMEOUT_S = 60.0


def fetch_run_config(connect: tuple[str, ...], zenoh_config: str | None,
                     timeout_s: float = CONFIG_TIMEOUT_S) -> tuple[dict, int]:
    """The resolved config and seed the run's launcher puts on ``rtp/launcher/config``; ``LaunchError`` when
    none comes within ``timeout_s``, ``UserError`` when the bus refuses this session."""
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
                return message["config"], int(message["seed"])
            time.sleep(0.02)
    finally:
        bus.close()
    raise LaunchError(f"no run's launcher at {', '.join(connect)} put its config ({keys.LAUNCHER_CONFIG}) within "
                      f"{timeout_s:g} s: is `rtp run ... --remote` running there, waiting for its devices?")


def device_command(role: str, config_file: Path, connect: tuple[str, ...], seed: int, zenoh_config: str | None,
                   serial: str | None, control_key: str | None) -> list[str]:
    """The device's command line, as the launcher would give it (``hw_emulators.devices.<role>``)."""
    if role not in DEVICE_ORDER:
        raise UserError(f"rtp node: {role!r} is not a device of the lab (allowed: {', '.join(DEVICE_ORDER)})")
    if role == "puma" and not serial:
        raise UserError("rtp node puma: --serial URL is needed (the PUMA's end of the velocity link)")
    if role != "puma" and serial:
        raise UserError(f"rtp node {role}: --serial is the PUMA's alone")
    cmd = [sys.executable, "-m", getattr(DevicesConfig(), role), "--config", str(config_file), "--seed", str(seed)]
    for endpoint in connect:
        cmd += ["--connect", endpoint]
    for flag, value in (("--zenoh-config", zenoh_config), ("--serial", serial), ("--control-key", control_key)):
        if value:
            cmd += [flag, value]
    return cmd


def run_node(role: str, connect: tuple[str, ...], out_dir: Path, config: str | None = None, seed: int = 0,
             zenoh_config: str | None = None, serial: str | None = None, control_key: str | None = None,
             timeout_s: float = CONFIG_TIMEOUT_S) -> int:
    """Fetch (or load) the run's config, run the device as a child until it ends; its exit status."""
    if config is not None:
        resolved, seed = load_config(config).to_dict(), seed
    else:
        print(f"rtp node {role}: waiting for the run's config at {', '.join(connect)}", file=sys.stderr, flush=True)
        resolved, seed = fetch_run_config(connect, zenoh_config, timeout_s)
    out_dir.mkdir(parents=True, exist_ok=True)
    config_file = out_dir / f"{role}_config.json"
    config_file.write_text(json.dumps(resolved))
    cmd = device_command(role, config_file, connect, seed, zenoh_config, serial, control_key)
    print(f"rtp node {role}: run {resolved['experiment']['id']}, seed {seed}; config {config_file}",
          file=sys.stderr, flush=True)
    child = subprocess.Popen(cmd)
    # Ctrl-C reaches the child through the terminal's process group; a SIGTERM to the node is passed on
    previous = signal.signal(signal.SIGTERM, lambda *_: child.terminate())
    try:
        while True:
            try:
                return child.wait()
            except KeyboardInterrupt:
                continue  # the child has it too, and stops within its loop's period
    finally:
        signal.signal(signal.SIGTERM, previous)
        if child.poll() is None:
            child.kill()
            child.wait()
