"""The lab across two hosts: two network namespaces the test makes and removes itself, joined by a veth pair with
addresses of 192.0.2.0/24 (reserved for documentation: nothing leaves the machine). The run's host (namespace
A, 192.0.2.1) runs the launcher, the zenoh router, the camera and the workstation (``rtp run --listen
tcp/192.0.2.1:PORT --remote puma,two_link``); the robots' host (namespace B, 192.0.2.2) runs each robot with
``rtp node``, joined through the router with its role's file, as docs/SECURITY.md and docs/HARDWARE.md say. The
velocity cable is the run's pty pair (a file both namespaces see, as a serial cable joins two PCs).

Checked: the run ends as a one-host run of the same config and seed does (verdict, RMS within 2 cm per axis),
and a node with a made-up password is refused at once (one line, exit 2)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import uuid
from pathlib import Path

import pytest
from child_process import Proc

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

HOST_A, HOST_B = "192.0.2.1", "192.0.2.2"
PORT = 7447
LOAD_REASONS = ("missed", "arrived late", "slow")  # what a loaded shared host may cost a run


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


def _namespaces_unavailable() -> str:
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2) on this host"
    probe = f"rtp-probe-{uuid.uuid4().hex[:6]}"
    try:
        _ip("netns", "add", probe)
    except (subprocess.CalledProcessError, OSError) as exc:
        return f"cannot make a network namespace here: {exc}"
    _ip("netns", "del", probe)
    return ""


@pytest.fixture
def two_hosts():
    """(namespace A, namespace B), joined by a veth pair, A at 192.0.2.1/24 and B at 192.0.2.2/24; removed after."""
    if reason := _namespaces_unavailable():
        pytest.skip(reason)
    tag = uuid.uuid4().hex[:6]
    a, b = f"rtp-a-{tag}", f"rtp-b-{tag}"
    made: list[str] = []
    try:
        for ns in (a, b):
            _ip("netns", "add", ns)
            made.append(ns)
        _ip("link", "add", f"rtpa{tag}", "type", "veth", "peer", "name", f"rtpb{tag}")
        for ns, dev, address in ((a, f"rtpa{tag}", HOST_A), (b, f"rtpb{tag}", HOST_B)):
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", f"{address}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield a, b
    finally:
        for ns in made:  # the veth pair goes with its namespaces
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)


def _run_args(out: Path, *extra: str) -> list[str]:
    return ["rt_pipeline", "run", "exp2_set1", "--quiet", "--out", str(out), "--json", str(out / "report.json"),
            *extra]


def _judged(code: int, report: dict) -> None:
    if code == 3:  # degraded only for what a loaded host costs
        assert all(any(word in r for word in LOAD_REASONS) for r in report["reasons"]), report["reasons"]
    else:
        assert code == 0 and report["verdict"] == "ok", (code, report["reasons"])


def test_robots_on_another_host_give_the_one_host_result(tmp_path: Path, two_hosts) -> None:
    a, b = two_hosts
    in_a, in_b = ("ip", "netns", "exec", a), ("ip", "netns", "exec", b)
    procs: list[Proc] = []
    try:
        hub = f"tcp/{HOST_A}:{PORT}"
        out = tmp_path / "two_hosts"
        run = Proc(_run_args(out, "--listen", hub, "--remote", "puma,two_link"), tmp_path / "run.log", in_a)
        procs.append(run)
        line = run.wait_line(f"rtp run: bus hub {hub}; bus secured (role files in ", 60)
        security = Path(line.split("role files in ")[1].split(")")[0])
        run_dir = security.parent
        bad = tmp_path / "guessed.json5"
        bad.write_text(json.dumps({"mode": "client", "transport": {"auth": {"usrpwd": {
            "user": "puma", "password": "guessed"}}}}))
        refused = Proc(["rt_pipeline", "node", "puma", "--connect", hub, "--zenoh-config", str(bad), "--serial",
                        str(run_dir / "serial_puma"), "--out", str(tmp_path / "refused")], tmp_path / "bad.log", in_b)
        procs.append(refused)
        assert refused.wait(30) == 2, refused.lines
        assert any("cannot join the bus at" in ln for ln in refused.lines), refused.lines
        for role, extra in (("puma", ["--serial", str(run_dir / "serial_puma")]), ("two_link", [])):
            procs.append(Proc(["rt_pipeline", "node", role, "--connect", hub, "--zenoh-config",
                               str(security / f"{role}.json5"), "--out", str(tmp_path / "node"), *extra],
                              tmp_path / f"{role}.log", in_b))
        code = run.wait(240)
        for node in procs[2:]:
            assert node.wait(30) == 0, node.lines[-5:]  # the launcher's stop ended them
    finally:
        for p in procs:
            p.end()
    report = json.loads((out / "report.json").read_text())
    _judged(code, report)
    assert report["frames"]["tracked"] >= 260  # 9 s at 30 Hz
    one_host = tmp_path / "one_host"
    single = Proc(_run_args(one_host), tmp_path / "one_host.log")
    try:
        single_code = single.wait(240)
    finally:
        single.end()
    expected = json.loads((one_host / "report.json").read_text())
    _judged(single_code, expected)
    for axis in "xyz":
        assert abs(report["rms_m"][axis] - expected["rms_m"][axis]) < 0.02, (axis, report["rms_m"], expected["rms_m"])
