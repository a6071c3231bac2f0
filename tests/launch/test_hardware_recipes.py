"""The swaps of docs/HARDWARE.md done as a lab does them, each end started by the test and ended by its PID:

- a serial cable: a pseudo-terminal pair made by ``python -m rt_pipeline.io.serial_link pty-pair`` stands in for
  it; the workstation opens one end (``link.url``), the emulated PUMA the other (``link.puma_url``), and the
  PUMA's clock is 1000 s off the workstation's, as a robot PC's would be without clock sync;
- devices that join the bus from outside and footage as the camera: the PUMA and the two-link run as processes
  the test starts itself, joined to the run through its configured hub endpoint (``bus.hub``), the camera is
  the cable run's frames played from a folder, and the result agrees with the cable run's, whose devices the
  launcher started.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from child_process import Proc

from rt_pipeline.cli import main
from rt_pipeline.io.bus import free_tcp_port
from rt_pipeline.io.recorder import FRAME_TOPIC, read_recording

ROOT = Path(__file__).resolve().parents[2]
BASE = ROOT / "configs" / "exp2_set1.toml"
DURATION_S = 5.0
#: what a loaded shared host may cost a run beyond the swap itself: loops missing periods, late frames
LOAD_REASONS = ("missed", "arrived late", "slow")

pytestmark = pytest.mark.realtime


def write_config(path: Path, body: str) -> Path:
    path.write_text(f'base = "{BASE}"\n\n{body}\n', encoding="utf-8")
    return path


def cable(tmp_path: Path) -> tuple[Proc, dict]:
    """The cable stand-in: a pty pair in a process of its own, its two ends printed as JSON."""
    proc = Proc(["rt_pipeline.io.serial_link", "pty-pair", "--link-a", str(tmp_path / "robot_end"),
                 "--link-b", str(tmp_path / "workstation_end")], tmp_path / "cable.log")
    ends = json.loads(proc.wait_line('"a"', 20))
    return proc, ends


def run_args(config: Path, out: Path) -> list[str]:
    return ["rt_pipeline", "run", str(config), "--duration", str(DURATION_S), "--quiet", "--out", str(out),
            "--json", str(out / "report.json")]


def judged_ok(code: int, report: dict) -> None:
    """Exit 0 with an ok verdict; or degraded only for what a loaded host costs (never the swap's doing)."""
    reasons = report["reasons"]
    if code == 3:
        assert all(any(word in r for word in LOAD_REASONS) for r in reasons), reasons
    else:
        assert code == 0 and report["verdict"] == "ok", (code, reasons)


@pytest.fixture(scope="module")
def cable_run(tmp_path_factory) -> tuple[int, dict, str, dict, Path]:
    """Recipe 1: the emulated PUMA on one end of the cable, the workstation on the other, the PUMA's clock 1000 s
    off; (exit status, report, the hub line, the cable's ends, the output folder)."""
    tmp_path = tmp_path_factory.mktemp("cable")
    wire, ends = cable(tmp_path)
    try:
        config = write_config(tmp_path / "cable.toml", f'[link]\nurl = "{ends["b"]}"\npuma_url = "{ends["a"]}"\n'
                                                       "emulated_clock_offset_s = 1000.0")
        out = tmp_path / "out"
        run = Proc(run_args(config, out), tmp_path / "run.log")
        try:
            hub_line = run.wait_line("rtp run: bus hub tcp/127.0.0.1:", 60)
            code = run.wait(240)
        finally:
            run.end()
    finally:
        wire.end()
    return code, json.loads((out / "report.json").read_text()), hub_line, ends, out


def test_a_serial_cable_with_a_robot_pc_on_its_own_clock(cable_run) -> None:
    code, report, hub_line, ends, out = cable_run
    assert ends["b"] in hub_line and ends["a"] in hub_line
    judged_ok(code, report)
    v = report["velocity_messages"]
    assert v["received"] == v["sent"] > 25 * DURATION_S and v["crc_errors"] == 0 and v["gaps"] == 0
    assert report["degraded_frames"]["stale"] == 0  # every sample placed on the workstation's clock
    rec = read_recording(out / "exp2_set1_realtime_seed0.mcap", skip=(FRAME_TOPIC,))
    hub = hub_line.split("bus hub ")[1].split(";")[0]
    assert rec.run["hub"] == hub == rec.config["bus"]["hub"]


def test_devices_outside_the_launcher_and_footage_as_the_camera(tmp_path: Path, cable_run) -> None:
    """Recipes 3 and 5 in one run, compared with recipe 1's: the PUMA and the two-link as processes the test
    starts, joined through a fixed hub, the PUMA on a cable of its own; the camera is the cable run's frames,
    exported with ``rtp frames`` and played from a folder by their own time stamps (started at the run's start,
    stamped on its clock). The same experiment as the cable run, whose devices the launcher started."""
    footage = tmp_path / "footage"
    assert main(["frames", str(cable_run[4] / "exp2_set1_realtime_seed0.mcap"), "--out", str(footage)]) == 0
    exported = len(list(footage.glob("*.png")))
    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    wire, ends = cable(tmp_path)
    procs: list[Proc] = []
    try:
        config = write_config(tmp_path / "outside.toml",
                              '[devices]\npuma = "external"\ntwo_link = "external"\ncamera = "external"\n'
                              'wait_for = ["puma", "two_link"]\n'
                              f'[camera]\nsource_url = "folder:{footage}"\nsource_pacing = "timestamps"\n'
                              f'[link]\nurl = "{ends["b"]}"\n[bus]\nhub = "{hub}"')
        out = tmp_path / "outside"
        run = Proc(run_args(config, out), tmp_path / "run.log")
        procs.append(run)
        line = run.wait_line(f"rtp run: bus hub {hub}", 60)
        resolved = line.split("run config ")[1].strip()  # the run's config, as the launcher wrote it
        run_dir = Path(resolved).parent
        common = ["--config", resolved, "--connect", hub, "--control-key", str(run_dir / "control.key")]
        procs.append(Proc(["hw_emulators.devices.puma", *common, "--serial", ends["a"],
                           "--zenoh-config", str(run_dir / "security" / "puma.json5")], tmp_path / "puma.log"))
        procs.append(Proc(["hw_emulators.devices.two_link", *common,
                           "--zenoh-config", str(run_dir / "security" / "two_link.json5")], tmp_path / "two_link.log"))
        code = run.wait(240)
        for p in procs[1:]:
            assert p.wait(30) == 0, p.lines[-5:]  # the launcher's stop command ended them
    finally:
        for p in procs:
            p.end()
        wire.end()
    report = json.loads((out / "report.json").read_text())
    judged_ok(code, report)
    # every exported frame received and tracked (a slow host renders fewer in the cable run: at least 2 s of them)
    assert report["frames"]["received"] == report["frames"]["tracked"] == exported >= 60
    expected = cable_run[1]
    for axis in "xyz":
        assert abs(report["rms_m"][axis] - expected["rms_m"][axis]) < 0.02, (axis, report["rms_m"],
                                                                            expected["rms_m"])
