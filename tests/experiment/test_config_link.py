"""The serial link's two ends, the bus hub and the devices that join from outside, as the config loader
checks them: a config that would give both ends one port, or use loop:// across two processes, is refused in
one line naming the file and key (``rtp run`` exits 2 on it)."""

from __future__ import annotations

from pathlib import Path

import pytest

from rt_pipeline.cli import main
from rt_pipeline.errors import ConfigError
from rt_pipeline.experiment.config import CONFIG_DIR, load_config

BASE = CONFIG_DIR / "exp2_set1.toml"


def child(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "child.toml"
    path.write_text(f'base = "{BASE}"\n\n{body}\n', encoding="utf-8")
    return path


def refused(path: Path, key: str, *words: str) -> str:
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = str(info.value)
    assert "\n" not in text and str(path) in text and info.value.key == key, text
    for word in words:
        assert word in text, (word, text)
    return text


def test_the_default_is_a_pty_pair_made_by_the_launcher() -> None:
    cfg = load_config("exp2_set1")
    assert cfg.link.url == "pty" and cfg.link.puma_url == "" and cfg.link.sample_clock == "arrival"
    assert cfg.bus.hub == "tcp/127.0.0.1:0" and cfg.devices.wait_for == ()


def test_both_ends_on_one_port_are_refused(tmp_path) -> None:
    refused(child(tmp_path, '[link]\nurl = "/dev/ttyUSB0"\npuma_url = "/dev/ttyUSB0"'), "link.puma_url", "same port")


def test_one_port_under_two_names_is_refused(tmp_path) -> None:
    port = tmp_path / "ttyX"
    port.write_text("")
    alias = tmp_path / "by-id"
    alias.symlink_to(port)
    refused(child(tmp_path, f'[link]\nurl = "{port}"\npuma_url = "faulty://{alias}?seed=1&drop=0.1"'),
            "link.puma_url", "same port")


@pytest.mark.parametrize("key", ["url", "puma_url"])
def test_loop_across_processes_is_refused(tmp_path, key) -> None:
    other = "puma_url" if key == "url" else "url"
    body = f'[link]\n{key} = "loop://"\n{other} = "/dev/ttyS9"'
    refused(child(tmp_path, body), f"link.{key}", "loop://", "two processes")
    refused(child(tmp_path, f'[link]\n{key} = "faulty://loop://?seed=1"\n{other} = "/dev/ttyS9"'), f"link.{key}")


def test_a_cable_needs_the_emulated_pumas_end(tmp_path) -> None:
    refused(child(tmp_path, '[link]\nurl = "/dev/ttyUSB0"'), "link.puma_url", "other end", "external")


def test_an_external_puma_opens_no_end_here(tmp_path) -> None:
    cfg = load_config(child(tmp_path, '[devices]\npuma = "external"\n[link]\nurl = "/dev/ttyUSB0"'))
    assert cfg.link.puma_url == ""
    refused(child(tmp_path, '[devices]\npuma = "external"\n[link]\nurl = "/dev/ttyUSB0"\npuma_url = "/dev/ttyUSB1"'),
            "link.puma_url", "external")


def test_a_pty_pair_takes_no_puma_url(tmp_path) -> None:
    refused(child(tmp_path, '[link]\npuma_url = "/dev/ttyUSB1"'), "link.puma_url", "pty")


@pytest.mark.parametrize("hub", ["127.0.0.1:7447", "udp/127.0.0.1:7447", "tcp/127.0.0.1", "tcp/127.0.0.1:70000",
                                 "tcp/:7447"])
def test_a_hub_that_is_no_tcp_endpoint_is_refused(tmp_path, hub) -> None:
    refused(child(tmp_path, f'[bus]\nhub = "{hub}"'), "bus.hub", "tcp/HOST:PORT")


def test_waiting_for_a_device_the_launcher_starts_is_refused(tmp_path) -> None:
    refused(child(tmp_path, '[devices]\nwait_for = ["puma"]'), "devices.wait_for", "not 'external'")
    refused(child(tmp_path, '[devices]\nwait_for = ["arm"]'), "devices.wait_for", "allowed")
    cfg = load_config(child(tmp_path, '[devices]\ntwo_link = "external"\nwait_for = ["two_link"]'))
    assert cfg.devices.wait_for == ("two_link",)


def test_rtp_run_exits_2_in_one_line_on_a_shared_port(tmp_path, capsys) -> None:
    path = child(tmp_path, '[link]\nurl = "/dev/ttyUSB0"\npuma_url = "/dev/ttyUSB0"')
    assert main(["run", str(path), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "link.puma_url" in err[0]


def test_an_even_klt_window_is_refused_at_load(tmp_path) -> None:
    refused(child(tmp_path, "[tracker]\nwindow_px = 20"), "tracker.window_px", "odd")


def test_port_zero_in_any_spelling_picks_a_free_port() -> None:
    from rt_pipeline.io.bus import resolve_hub

    for hub in ("tcp/127.0.0.1:0", "tcp/127.0.0.1:00"):
        host, _, port = resolve_hub(hub).rpartition(":")
        assert host == "tcp/127.0.0.1" and int(port) > 0
    assert resolve_hub("tcp/127.0.0.1:7447") == "tcp/127.0.0.1:7447"


def test_what_only_the_emulated_pumas_end_can_take_is_refused_elsewhere(tmp_path) -> None:
    refused(child(tmp_path, '[link]\nurl = "/dev/ttyUSB0"\npuma_url = "pty"'), "link.puma_url", "link.url")
    refused(child(tmp_path, '[devices]\npuma = "external"\n[link]\nurl = "/dev/ttyUSB0"\ninject = "drop=0.1"'),
            "link.inject", "external")
    refused(child(tmp_path, '[link]\nurl = "/dev/ttyUSB0"\npuma_url = "spy:///dev/ttyUSB0?file=x.txt"'),
            "link.puma_url", "same port")


@pytest.mark.parametrize("bad", ["../../x", "/tmp/x", "a/b", "", ".", "..", "x" * 65, "run 1", "-x"])
def test_an_experiment_id_that_is_no_plain_file_name_is_refused(tmp_path, bad) -> None:
    """experiment.id names the run's files under --out: a path in it would write outside."""
    refused(child(tmp_path, f'[experiment]\nid = "{bad}"'), "experiment.id", "names the run's files")
