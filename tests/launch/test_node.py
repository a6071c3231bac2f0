"""``rtp node`` and ``rtp run --listen/--remote`` at their edges: what each refuses, in one line. The run across
hosts itself is tests/launch/test_across_hosts.py."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import pytest

from rt_pipeline.cli import main
from rt_pipeline.errors import UserError
from rt_pipeline.experiment.config import load_config
from rt_pipeline.io.bus import free_tcp_port
from rt_pipeline.launch.node import device_command
from rt_pipeline.launch.realtime import with_remote_devices


def test_remote_devices_are_external_waited_for_and_need_a_secured_bus() -> None:
    cfg = with_remote_devices(load_config("exp2_set1"), "tcp/192.0.2.1:7447", ("puma", "two_link"))
    assert cfg.bus.hub == "tcp/192.0.2.1:7447"
    assert (cfg.devices.puma, cfg.devices.two_link) == ("external", "external")
    assert cfg.devices.camera != "external" and cfg.devices.wait_for == ("puma", "two_link")
    open_bus = load_config("exp2_set1")
    open_bus = dataclasses.replace(open_bus, bus=dataclasses.replace(open_bus.bus, security="off"))
    with pytest.raises(UserError, match="--remote needs a secured bus"):
        with_remote_devices(open_bus, None, ("puma",))
    with pytest.raises(UserError, match="not a device of the lab"):
        with_remote_devices(load_config("exp2_set1"), None, ("arm",))


def test_the_node_gives_the_device_what_the_launcher_would(tmp_path: Path) -> None:
    cmd = device_command("puma", tmp_path / "c.json", ("tcp/192.0.2.1:7447",), 3, "puma.json5", "/dev/ttyUSB0", None)
    assert cmd[1:] == ["-m", "hw_emulators.devices.puma", "--config", str(tmp_path / "c.json"), "--seed", "3",
                       "--connect", "tcp/192.0.2.1:7447", "--zenoh-config", "puma.json5", "--serial", "/dev/ttyUSB0"]
    with pytest.raises(UserError, match="--serial URL is needed"):
        device_command("puma", tmp_path / "c.json", ("tcp/x:1",), 0, None, None, None)
    with pytest.raises(UserError, match="the PUMA's alone"):
        device_command("camera", tmp_path / "c.json", ("tcp/x:1",), 0, None, "/dev/ttyUSB0", None)


def test_a_node_with_no_run_to_join_says_so_and_fails(tmp_path: Path, capsys) -> None:
    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    start = time.monotonic()
    code = main(["node", "two_link", "--connect", hub, "--timeout", "1", "--out", str(tmp_path)])
    assert code == 1 and time.monotonic() - start < 10
    err = capsys.readouterr().err
    assert f"no run's launcher at {hub} put its config" in err


def test_bad_endpoints_and_device_names_are_usage_errors(capsys) -> None:
    assert main(["node", "puma", "--connect", "192.0.2.1:7447"]) == 2
    assert "expected a zenoh endpoint tcp/HOST:PORT" in capsys.readouterr().err
    assert main(["run", "exp2_set1", "--remote", "puma,arm"]) == 2
    assert "unknown device 'arm'" in capsys.readouterr().err
    assert main(["run", "exp2_set1", "--mode", "lockstep", "--remote", "puma"]) == 2
    assert "for a real-time run" in capsys.readouterr().err
