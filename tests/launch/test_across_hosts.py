"""The lab across two hosts: two network namespaces the test makes and removes itself, joined by a veth pair with
addresses of 192.0.2.0/24 (reserved for documentation: nothing leaves the machine). The run's host (namespace
A, 192.0.2.1) runs the launcher, the zenoh router, the camera and the workstation (``rtp run --listen
tcp/192.0.2.1:PORT --remote puma,two_link``); the robots' host (namespace B, 192.0.2.2) runs each robot with
``rtp node``, joined through the router with its role's file, as docs/SECURITY.md and docs/HARDWARE.md say. The
velocity cable is the run's pty pair (a file both namespaces see, as a serial cable joins two PCs). The robots'
host has a clock of its own: a time namespace sets its CLOCK_MONOTONIC 1000 s ahead of the run's host's, and
each node measures that offset before its device starts.

Checked: the run (``rtp bench``'s, with its side measurements) ends as a one-host run of the same config and seed
does (verdict, RMS within 2 cm per axis), each node's clock offset is the time namespace's within 100 us and the
bench's stages that cross are aligned by it, and a node with a made-up password is refused
at once (one line, exit 2). A cut of the link between the hosts (A's interface down for 1 s, then up) is found
within the stale limits: the robots hold their arms, the run ends failed with a line that names the lost
devices, and everything received before the cut is recorded, on each host. Each host records its own
devices' 1 kHz state (``rtp node``'s log), which does not cross; ``rtp report`` merges the logs. What crosses
between the hosts, both ways, is under a tenth of the payloads a second of the one-host bus sending each 1 kHz
sample as its own payload, and under the one-host bus with its batches."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import time
import uuid
from pathlib import Path

import pytest
from child_process import Proc

from rt_pipeline.io.recorder import FRAME_TOPIC, read_recording

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

HOST_A, HOST_B = "192.0.2.1", "192.0.2.2"
PORT = 7447
CLOCK_OFFSET_S = 1000  # the robots' host's clock ahead of the run's host's
DURATION_S = 6.0  # of the 9 s set: 3 s past its settle time, enough to compare the RMS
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
    """(namespace A, namespace B, A's interface), joined by a veth pair, A at 192.0.2.1/24 and B at 192.0.2.2/24;
    removed after."""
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
        yield a, b, f"rtpa{tag}"
    finally:
        for ns in made:  # the veth pair goes with its namespaces
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)


def _run_args(out: Path, *extra: str) -> list[str]:
    return ["rt_pipeline", "run", "exp2_set1", "--duration", str(DURATION_S), "--quiet", "--out", str(out),
            "--json", str(out / "report.json"), *extra]


#: what crosses between the hosts: the robots' streams to the run's host, the launcher's to the robots' host
CROSSING = ("rtp/puma/", "rtp/two_link/", "rtp/launcher/")


def _rate(rec, prefixes: tuple[str, ...], samples: bool = False) -> float:
    """Payloads (or, with ``samples``, the samples in them) a second on the topics under ``prefixes``, over the
    run (first to last estimate). The recorder splits a batch into its samples, all with the batch's log time,
    so a payload is a distinct log time of a topic."""
    estimates = rec.log_times["rtp/observer/estimate"]
    lo, hi = min(estimates), max(estimates)
    count = 0
    for topic in rec.topics:
        if topic.startswith(prefixes):
            times = [t for t in rec.log_times[topic] if lo <= t <= hi]
            count += len(times) if samples else len(set(times))
    return count / ((hi - lo) / 1e9)


def _judged(code: int, report: dict) -> None:
    if code == 3:  # degraded only for what a loaded host costs
        assert all(any(word in r for word in LOAD_REASONS) for r in report["reasons"]), report["reasons"]
    else:
        assert code == 0 and report["verdict"] == "ok", (code, report["reasons"])


def _bench_args(out: Path, *extra: str) -> list[str]:
    return ["rt_pipeline", "bench", "exp2_set1", "--duration", str(DURATION_S), "--quiet", "--out", str(out),
            "--json", str(out / "bench.json"), *extra]


def _start_two_hosts(tmp_path: Path, a: str, b: str, procs: list[Proc], command=_run_args
                     ) -> tuple[Proc, list[Proc], Path]:
    """The run (``command``: rtp run, or rtp bench) on A waiting for its robots, a node with a made-up password
    refused on B, then both robots' nodes on B; (the run, the nodes, the run's folder)."""
    in_a, in_b = ("ip", "netns", "exec", a), ("ip", "netns", "exec", b)
    hub = f"tcp/{HOST_A}:{PORT}"
    out = tmp_path / "two_hosts"
    run = Proc(command(out, "--listen", hub, "--remote", "puma,two_link"), tmp_path / "run.log", in_a)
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
    assert any("cannot join the bus at" in ln and "password" in ln for ln in refused.lines), refused.lines
    # the robots' host keeps its own CLOCK_MONOTONIC, CLOCK_OFFSET_S ahead of the run's (a time namespace)
    own_clock = (*in_b, "unshare", "--time", f"--monotonic={CLOCK_OFFSET_S}", "--fork")
    nodes = [Proc(["rt_pipeline", "node", role, "--connect", hub, "--zenoh-config", str(security / f"{role}.json5"),
                   "--out", str(tmp_path / "node"), *extra], tmp_path / f"{role}.log", own_clock)
             for role, extra in (("puma", ["--serial", str(run_dir / "serial_puma")]), ("two_link", []))]
    procs.extend(nodes)
    return run, nodes, out


def test_robots_on_another_host_give_the_one_host_result(tmp_path: Path, two_hosts) -> None:
    """The run is rtp bench's (a run with its side measurements): its run's report, then what the bench says of
    the stages that cross (below)."""
    a, b, _ = two_hosts
    procs: list[Proc] = []
    try:
        run, nodes, out = _start_two_hosts(tmp_path, a, b, procs, command=_bench_args)
        code = run.wait(300)
        for node in nodes:
            assert node.wait(30) == 0, node.lines[-5:]  # the launcher's stop ended them
    finally:
        for p in procs:
            p.end()
    assert (out / "bench.json").exists(), (code, run.lines[-15:])  # a bench that ended without its numbers: why
    bench = json.loads((out / "bench.json").read_text())
    report = bench["run"]
    _judged(code, report)
    assert report["frames"]["tracked"] >= 170  # 6 s at 30 Hz
    assert report["truth_source"] == "truth"  # the robots' state stayed on their host: against the true poses
    run_log = out / "exp2_set1_bench_seed0.mcap"
    rec = read_recording(run_log, skip=(FRAME_TOPIC,))
    for role in ("puma", "two_link"):  # each node found its host's offset, and said so with its uncertainty
        estimate = rec.run["clocks"][role]
        assert abs(estimate["offset_ns"] + CLOCK_OFFSET_S * 10**9) < 100_000, estimate
        assert 0 < estimate["uncertainty_ns"] < 5_000_000 and estimate["pings"] >= 60, estimate
    # each host's own log: the robots' 1 kHz state is there, and did not cross to the run's host
    host_logs = [tmp_path / "node" / f"exp2_set1_{role}.mcap" for role in ("puma", "two_link")]
    for role, log in zip(("puma", "two_link"), host_logs, strict=True):
        assert f"rtp/{role}/state" not in rec.topics
        own = read_recording(log)
        assert own.run["mode"] == "node" and own.complete
        assert len(own.topics[f"rtp/{role}/state"]) > 6000  # 1 kHz over the 6 s run (and some pre-roll)
    merged_json = tmp_path / "merged.json"
    from rt_pipeline.cli import main  # the merge, as a user runs it on the run's host

    assert main(["report", str(run_log), *map(str, host_logs), "--json", str(merged_json),
                 "--out", str(tmp_path / "merged"), "--accept-degraded"]) == 0
    merged = json.loads(merged_json.read_text())
    assert merged["truth_source"] == "state"
    crossing = _rate(rec, CROSSING)
    one_host = tmp_path / "one_host"
    single = Proc(_run_args(one_host), tmp_path / "one_host.log")
    try:
        single_code = single.wait(240)
    finally:
        single.end()
    expected = json.loads((one_host / "report.json").read_text())
    _judged(single_code, expected)
    for result in (report, merged):
        for axis in "xyz":
            assert abs(result["rms_m"][axis] - expected["rms_m"][axis]) < 0.02, (axis, result["rms_m"],
                                                                                expected["rms_m"])
    one_host_rec = read_recording(one_host / "exp2_set1_realtime_seed0.mcap", skip=(FRAME_TOPIC,))
    batched, unbatched = _rate(one_host_rec, ("rtp/",)), _rate(one_host_rec, ("rtp/",), samples=True)
    print(f"payloads a second: between the hosts {crossing:.0f}; on the one-host bus {batched:.0f}, "
          f"{unbatched:.0f} with one sample a payload")
    assert crossing < unbatched / 10 and crossing < batched, (crossing, batched, unbatched)
    _the_bench_aligns_the_stages_that_cross_by_the_nodes_clock_offsets(bench)


def test_a_cut_link_between_the_hosts_ends_the_run_with_what_happened(tmp_path: Path, two_hosts) -> None:
    a, b, interface = two_hosts
    procs: list[Proc] = []
    try:
        run, nodes, out = _start_two_hosts(tmp_path, a, b, procs)
        run.wait_line("rtp run: camera, puma, two_link, workstation ready; started, t = 0 in 3.5 s", 120)
        time.sleep(5.5)  # the robots' pre-roll and 2 s of the run
        cut_ns = time.monotonic_ns()  # the namespaces share the machine's CLOCK_MONOTONIC
        _ip("-n", a, "link", "set", interface, "down")
        time.sleep(1.0)
        _ip("-n", a, "link", "set", interface, "up")
        code = run.wait(120)
        held = [n.wait_line("controlled stop, holding", 30) for n in nodes]  # each robot brought its arm to rest
        for node in nodes:
            node.wait(60)
    finally:
        for p in procs:
            p.end()
    assert code == 1, run.lines[-10:]
    lost = [ln for ln in run.lines if ln.startswith("rtp run: no health from ")]
    assert lost and "the link to its host is cut" in lost[0], run.lines[-10:]
    assert held
    rec = read_recording(out / "exp2_set1_realtime_seed0.mcap", skip=(FRAME_TOPIC,))
    assert rec.run["ended"] is True and rec.run["faults"][0]["kind"] == "lost"
    for role in ("puma", "two_link"):  # what was sent before the cut is in the run's log and in the host's own
        last = max(s["sample_time_ns"] for s in rec.topics[f"rtp/{role}/truth"])
        assert last > cut_ns - 200_000_000, (role, (cut_ns - last) / 1e6)
        own = read_recording(tmp_path / "node" / f"exp2_set1_{role}.mcap", skip=(FRAME_TOPIC,))
        assert own.complete and max(s["sample_time_ns"] for s in own.topics[f"rtp/{role}/state"]) > cut_ns


def _the_bench_aligns_the_stages_that_cross_by_the_nodes_clock_offsets(report: dict) -> None:
    """rtp bench with the robots on the other host, whose clock is 1000 s ahead: the stages that cross (the
    robots' truth to the run's host) are taken on the run's time base, which the nodes shift by their offset
    estimates, and the report says so; what runs on the other host is not claimed as measured here."""
    for role in ("puma", "two_link"):
        estimate = report["alignment"][role]
        assert abs(estimate["offset_ns"] + CLOCK_OFFSET_S * 10**9) < 100_000, estimate
        said = re.search(rf"{role} ([-+][0-9.]+) s \+- ([0-9]+) us", report["clock"])
        assert said and abs(float(said[1]) + CLOCK_OFFSET_S) < 1e-4, report["clock"]
        age = report["stages"][f"{role}_truth_age"]  # unaligned, this would be off by 1000 s
        assert age["n"] > 100 and 0 < age["p50"] < 50_000, age
        assert f"{role}_state_age" not in report["stages"]  # its 1 kHz state stays on its host
        assert role not in report["loops"] and role not in report["cpu"]["per_process"]
        assert not any(name.startswith(f"loop_lateness_{role}") for name in report["goals"])
        assert "node's log" in report["elsewhere"][role]
    assert "cpu_total_at_most_0.6_core" not in report["goals"]  # this host's processes are not all of it
    assert report["stages"]["end_to_end"]["n"] >= 170 and report["fidelity"]
