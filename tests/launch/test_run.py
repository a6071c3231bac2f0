"""The full pipeline: lockstep runs of every set, a real-time run with its four processes, a killed camera,
and replay. Each test starts and ends its own processes (by PID, through the launcher)."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rt_pipeline.errors import LaunchError
from rt_pipeline.experiment.config import list_experiments, load_config
from rt_pipeline.io.recorder import FRAME_TOPIC, read_recording
from rt_pipeline.launch.lockstep import run_lockstep
from rt_pipeline.launch.realtime import run_realtime
from rt_pipeline.study.analysis import analyse
from rt_pipeline.study.replay import replay
from rt_pipeline.wire.messages import ProcessState

ROOT = Path(__file__).resolve().parents[2]


def short(name: str, duration: float):
    cfg = load_config(name)
    return dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=duration))


@pytest.mark.parametrize("name", list_experiments())
def test_lockstep_run_of_every_set_writes_a_valid_recording_and_report(name: str, tmp_path: Path) -> None:
    cfg = short(name, 3.5)
    path = tmp_path / f"{name}.mcap"
    run_lockstep(cfg, seed=1, recording=path)
    rec = read_recording(path)
    assert rec.complete and rec.config["experiment"]["id"] == name
    summary = analyse(rec).summary()
    assert summary["verdict"] == "ok", summary["reasons"]
    frames = summary["frames"]
    assert frames["rendered"] == frames["received"] == round(3.5 * 30) + 1 and frames["lost"] == 0
    assert summary["velocity_messages"]["received"] == summary["velocity_messages"]["sent"]
    assert 0.005 < summary["tracking_rms_px"] < 1.0  # the symmetry fit takes over where the X-corner is small
    assert summary["initial_error_m"] > 0.5 and summary["final_error_m"] < summary["initial_error_m"]
    # each frame waited for the velocity sample after its exposure: u(t) interpolated up to it, never held
    sample_times = [v["sample_time_ns"] for v in rec.topics["rtp/workstation/velocity"]]
    estimates = rec.topics["rtp/observer/estimate"]
    assert all(sample_times[e["velocities_used"] - 1] >= e["sample_time_ns"] for e in estimates)


def test_replay_reproduces_the_run_exactly(tmp_path: Path) -> None:
    cfg = short("exp2_set3", 3.0)
    path = tmp_path / "run.mcap"
    run_lockstep(cfg, seed=4, recording=path)
    result = replay(read_recording(path))
    assert result.identical_to_recorded and len(result.estimates) == 91
    other = replay(read_recording(path), estimator="thesis")
    assert not other.identical_to_recorded  # another estimator, same measurements: a different estimate
    assert replay(read_recording(path), beta=0.004).estimator == "lmi"  # a design's beta: the lmi estimator
    # the command line: the same replay, and another estimator on the recording
    for extra, identical in (([], True), (["--estimator", "ekf"], False)):
        out = tmp_path / "replay.json"
        proc = subprocess.run([sys.executable, "-m", "rt_pipeline", "replay", str(path), *extra, "--json", str(out)],
                              capture_output=True, text=True, timeout=300, cwd=ROOT)
        assert proc.returncode == 0, proc.stderr
        report = json.loads(out.read_text())
        assert report["frames"] == 91 and report["identical"] is identical
        assert report["estimator"] == (extra[1] if extra else "riccati")  # the recorded one: the default
    bad = subprocess.run([sys.executable, "-m", "rt_pipeline", "replay", str(path), "--estimator", "ekf", "--beta",
                          "0.01"], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert bad.returncode == 2 and "--beta shapes a design" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.realtime
def test_realtime_run_loses_nothing_and_agrees_with_lockstep(tmp_path: Path) -> None:
    cfg = short("exp1_set4", 10.0)  # its target stays in view past the set's own 9 s
    rt_path, ls_path = tmp_path / "rt.mcap", tmp_path / "ls.mcap"
    run_realtime(cfg, seed=5, recording=rt_path, status=False)
    run_lockstep(cfg, seed=5, recording=ls_path)
    rt, ls = (analyse(read_recording(p, skip=(FRAME_TOPIC,))).summary() for p in (rt_path, ls_path))
    # every frame due is rendered or dropped and counted by the camera (a host too slow for a render drops the
    # older frames: a timing matter, bounded here at 10x the verdict's 10 per 1000); every rendered frame arrives
    camera = rt["loops"]["camera"]
    assert camera["periods"] == rt["frames"]["rendered"] + camera["missed"] == 301 and camera["missed"] <= 30
    assert rt["frames"]["rendered"] == rt["frames"]["received"] and rt["frames"]["lost"] == 0
    assert rt["velocity_messages"]["received"] == rt["velocity_messages"]["sent"] > 300
    assert rt["velocity_messages"]["crc_errors"] == 0 and rt["velocity_messages"]["gaps"] == 0
    # the robots replay the periods their loops missed (realtime.late_ticks): with every frame in and estimated
    # with all its inputs the real-time run is the lockstep one (0.01 mm here); a frame dropped by a slow host
    # changes it by that frame
    whole = camera["missed"] == 0 and not any(rt["degraded_frames"].values())
    for axis in "xyz":
        assert abs(rt["rms_m"][axis] - ls["rms_m"][axis]) < (0.001 if whole else 0.02), (axis, rt["rms_m"],
                                                                                          ls["rms_m"])
    assert set(rt["loops"]) >= {"puma", "two_link"}
    # the workstation's books on the bus (rtp/workstation/status), the last one after its final frame
    rec = read_recording(rt_path, skip=(FRAME_TOPIC,))
    assert rec.run["nice"] == (cfg.realtime.nice if os.geteuid() == 0 else 0)  # the run's processes' weight
    books = rec.topics["rtp/workstation/status"]
    assert books[-1]["frames"] == books[-1]["tracked"] == books[-1]["estimates"] == rt["frames"]["received"]
    assert books[-1]["velocities"] == rt["velocity_messages"]["received"]
    states = {h["state"] for h in rec.topics["rtp/workstation/health"]}
    assert {int(ProcessState.READY), int(ProcessState.RUNNING), int(ProcessState.STOPPING)} <= states


@pytest.mark.realtime
def test_a_killed_camera_ends_the_run_with_a_clear_message_and_a_readable_recording(tmp_path: Path) -> None:
    cfg = short("exp2_set1", 8.0)
    path = tmp_path / "killed.mcap"
    run_dir = path.with_suffix("")

    frames_seen = threading.Event()
    count = {"n": 0}

    def watch_frames(bus, _hub) -> None:
        def on_frame(_sample) -> None:
            count["n"] += 1
            if count["n"] == 60:  # two seconds into the run
                frames_seen.set()

        watch_frames.sub = bus.session.declare_subscriber("rtp/camera/frame", on_frame)

    def kill_camera_when_running() -> None:
        if not frames_seen.wait(timeout=90):
            return
        out = subprocess.run(["pgrep", "-f", f"hw_emulators.devices.camera --config {run_dir}"],
                             capture_output=True, text=True).stdout.split()
        for pid in out:
            os.kill(int(pid), signal.SIGKILL)

    killer = threading.Thread(target=kill_camera_when_running, daemon=True)
    killer.start()
    with pytest.raises(LaunchError, match="camera"):
        run_realtime(cfg, seed=1, recording=path, status=False, on_bus=watch_frames)
    frames_seen.set()
    killer.join(timeout=5)
    rec = read_recording(path)
    assert rec.topics.get("rtp/camera/frame") and rec.topics.get("rtp/puma/state")
    assert "camera" in rec.run["failure"]


@pytest.mark.realtime
def test_a_real_time_run_that_received_no_velocity_fails_with_exit_1(tmp_path: Path) -> None:
    config = tmp_path / "silent_link.toml"
    config.write_text(f'base = "{ROOT / "configs" / "exp2_set1.toml"}"\n[link]\ninject = "drop=1.0"\n')
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "rt_pipeline", "run", str(config), "--duration", "2", "--quiet",
                           "--out", str(out), "--json", str(out / "r.json")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    report = json.loads((out / "r.json").read_text())
    assert report["verdict"] == "failed" and report["velocity_messages"]["received"] == 0
    assert any("no velocity received" in r for r in report["reasons"])
    assert "verdict: failed" in proc.stdout and "nan" not in proc.stdout


def test_rtp_run_lockstep_command_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "rt_pipeline", "run", "exp1_set3", "--mode", "lockstep",
                           "--duration", "4", "--out", str(out), "--json", str(out / "r.json")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "r.json").read_text())
    for key in ("experiment", "mode", "seed", "duration_s", "settle_s", "rms_m", "thesis_rms_m", "time_to_5cm_s",
                "tracking_rms_px", "velocity_rms_mps", "frames", "velocity_messages", "loops", "recording", "verdict",
                "reasons", "degraded_frames", "serial", "prediction"):
        assert key in data
    assert data["mode"] == "lockstep" and Path(data["recording"]).exists()
    assert np.isfinite(data["rms_m"]["x"])


def test_reproduce_writes_the_tables_and_redoes_the_kc_experiment(tmp_path: Path) -> None:
    out = tmp_path / "repro"
    proc = subprocess.run([sys.executable, "-m", "rt_pipeline", "reproduce", "--sets", "exp1_set1", "--seeds", "1",
                           "--estimators", "lmi", "--duration", "4", "--out", str(out), "--quiet"],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    text = (out / "summary.md").read_text()
    assert "| exp1_set1 |" in text and "| 1.60 |" in text  # our row beside Table 5-3's x value, in mm
    headline = text.index("## Headline: riccati (the project's default estimator) against the thesis")
    assert headline < text.index("## Estimator: riccati (the default)") < text.index("## Estimator: lmi")
    assert re.search(r"\d of 3 set-axis RMS values at or below the thesis's", text)
    assert "±" not in text and "seed 0 per set" in text  # one seed: no spread
    assert "Re-estimated Kc" in text and "| exp1_set2 | z |" in text and "| exp2_set1 | z |" in text
    assert "Warning" not in proc.stderr, proc.stderr
    # the runs are deterministic: one process at a time gives the same summary as one per core (the default)
    serial = tmp_path / "serial"
    assert subprocess.run([sys.executable, "-m", "rt_pipeline", "reproduce", "--sets", "exp1_set1", "--seeds", "1",
                           "--estimators", "lmi", "--duration", "4", "--out", str(serial), "--quiet", "--jobs", "1"],
                          cwd=ROOT, capture_output=True, text=True, timeout=600).returncode == 0
    assert (serial / "summary.md").read_text() == text
    bad = subprocess.run([sys.executable, "-m", "rt_pipeline", "reproduce", "--sets", "nope"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "unknown set" in bad.stderr and "Traceback" not in bad.stderr


def test_the_workstation_takes_frames_from_the_configured_url(tmp_path: Path) -> None:
    """The real-camera swap: camera.source_url names an OpenCV-readable source instead of the emulated camera."""
    import cv2

    from rt_pipeline.nodes.inputs import SourceFrames, frame_input

    folder = tmp_path / "frames"
    folder.mkdir()
    for k in range(3):
        cv2.imwrite(str(folder / f"{k:03d}.png"), np.full((480, 640), 40 * k, np.uint8))
    cfg = load_config("exp1_set1")
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, source_url=f"folder:{folder}"))
    frames = frame_input(cfg, bus=None)
    frames.start(time.monotonic_ns())  # the run's t = 0: nothing is read before it
    try:
        assert isinstance(frames, SourceFrames)
        got, deadline = [], time.monotonic() + 5.0
        while len(got) < 3 and time.monotonic() < deadline:
            got += frames.poll()
            time.sleep(0.01)
        assert [int(r.image[0, 0]) for r in got] == [0, 40, 80]
    finally:
        frames.close()


def test_the_status_line_ends_with_a_newline_in_a_log(capsys):
    from rt_pipeline.launch.realtime import _StatusLine

    status = _StatusLine(True)
    status.update(1.0, {}, {"rtp/camera/frame": 3, "rtp/observer/estimate": 2})
    status.close()
    print("run took 1.0 s")
    err = capsys.readouterr().err
    assert "frames 3 | estimates 2" in err and err.endswith("\n")


def test_a_lockstep_runs_analysis_from_memory_equals_the_one_from_its_file(tmp_path: Path) -> None:
    """rtp run and rtp reproduce analyse a lockstep run from memory (io.recorder.MemoryRecorder): the same
    numbers, verdict and counts as from its file read back, also with held frames, lost ones and a NaN pixel."""
    cfg = short("exp2_set1", 5.0)
    cfg = dataclasses.replace(cfg, faults=dataclasses.replace(
        cfg.faults, schedule="velocity_dropout 2 2.5; marker_out_of_view 3 3.3"))
    path = tmp_path / "run.mcap"
    result = run_lockstep(cfg, seed=4, recording=path, notices=False, in_memory=True)
    from_memory = analyse(result.recording).summary()
    from_file = analyse(read_recording(path, skip=(FRAME_TOPIC,))).summary()
    assert from_memory.pop("recording") == from_file.pop("recording") == str(path)
    assert from_memory["degraded_frames"]["held"] > 0 and from_memory["frames"]["lost"] > 0
    assert json.dumps(from_memory, sort_keys=True, default=str) == json.dumps(from_file, sort_keys=True, default=str)
    without_file = run_lockstep(cfg, seed=4, notices=False, in_memory=True).recording
    assert analyse(without_file).summary()["rms_m"] == from_file["rms_m"]
