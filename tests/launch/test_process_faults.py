"""A robot or camera process killed (SIGKILL) or hung (SIGSTOP) mid-run: the launcher detects it within 0.5 s,
ends the run or goes on as configured, and the recording stays readable and complete up to the fault."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from rt_pipeline.errors import LaunchError
from rt_pipeline.experiment.config import load_config
from rt_pipeline.io.recorder import read_recording
from rt_pipeline.launch.realtime import run_realtime
from rt_pipeline.wire.messages import robot_states_in

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

MODULES = {"puma": "hw_emulators.devices.puma", "camera": "hw_emulators.devices.camera"}


def _config(duration_s: float, on_fault: str = "stop"):
    cfg = load_config("exp1_set4")
    return dataclasses.replace(
        cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=duration_s),
        realtime=dataclasses.replace(cfg.realtime, on_process_fault=on_fault))


class _Injector(threading.Thread):
    """Sends ``sig`` to the run's ``device`` process once ``after`` messages of its stream have come through the
    launcher's bus (so well into the run), noting the monotonic time of the signal; cleans up by PID."""

    def __init__(self, run_dir: Path, device: str, sig: int, after: int) -> None:
        super().__init__(daemon=True)
        self.run_dir, self.device, self.sig, self.after = run_dir, device, sig, after
        self.pids: list[int] = []
        self.sent_ns = 0
        self.seen = 0
        self.due = threading.Event()

    def attach(self, bus, _hub: str) -> None:
        def on_sample(sample) -> None:
            self.seen += robot_states_in(sample.payload.to_bytes()) or 1  # a batch of 1 kHz samples counts each
            if self.seen >= self.after:
                self.due.set()

        self._sub = bus.session.declare_subscriber(_stream_key(self.device), on_sample)

    def run(self) -> None:
        if not self.due.wait(timeout=120):
            return
        pattern = f"{MODULES[self.device]} --config {self.run_dir}"
        out = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True).stdout.split()
        self.pids = [int(p) for p in out]
        self.sent_ns = time.monotonic_ns()
        for pid in self.pids:
            os.kill(pid, self.sig)

    def cleanup(self) -> None:
        for pid in self.pids:
            for sig in (signal.SIGCONT, signal.SIGKILL):
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    break


def _run_with_fault(tmp_path: Path, device: str, sig: int, on_fault: str = "stop", duration_s: float = 6.0,
                    after_s: float = 3.0):
    cfg = _config(duration_s, on_fault)
    path = tmp_path / f"{device}_{sig}.mcap"
    rate = 30 if device == "camera" else 1000
    injector = _Injector(path.with_suffix(""), device, sig, after=round(after_s * rate))
    injector.start()
    error = None
    try:
        run_realtime(cfg, seed=2, recording=path, status=False, on_bus=injector.attach)
    except LaunchError as exc:
        error = exc
    finally:
        injector.due.set()
        injector.join(timeout=5)
        injector.cleanup()
    return error, read_recording(path), injector


def _stream_key(device: str) -> str:
    return "rtp/camera/frame" if device == "camera" else "rtp/puma/state"


@pytest.mark.parametrize(("device", "sig"), [("puma", signal.SIGKILL), ("camera", signal.SIGSTOP),
                                             ("puma", signal.SIGSTOP)])
def test_a_dead_or_hung_process_is_detected_within_half_a_second_and_the_recording_is_whole(tmp_path, device, sig):
    error, rec, injector = _run_with_fault(tmp_path, device, sig)
    assert injector.sent_ns, "the fault was never injected"
    assert error is not None and device in str(error)
    assert ("not responding" if sig == signal.SIGSTOP else "killed by signal 9") in str(error)
    assert rec.complete
    faults = rec.run["faults"]
    assert [f["process"] for f in faults] == [device]
    delay_s = (faults[0]["detected_ns"] - injector.sent_ns) / 1e9
    print(f"{device} {signal.Signals(sig).name}: detected after {delay_s * 1000:.0f} ms")
    assert 0.0 < delay_s < 0.5, delay_s
    # complete up to the fault: the device's stream has no gap in its sequence numbers but the camera's own drops
    # (a frame it had no time to render is dropped and counted in its health; up to 3 more in its last 100 ms)
    seqs = [m["seq"] for m in rec.topics[_stream_key(device)]]
    assert seqs == sorted(set(seqs))
    dropped = rec.topics["rtp/camera/health"][-1]["missed"] + 3 if device == "camera" else 0
    assert seqs[-1] - seqs[0] + 1 - len(seqs) <= dropped
    assert len(seqs) >= injector.after  # everything up to the fault


def test_with_continue_the_run_goes_on_without_the_hung_camera(tmp_path):
    error, rec, injector = _run_with_fault(tmp_path, "camera", signal.SIGSTOP, on_fault="continue")
    assert error is None and injector.sent_ns
    assert [f["process"] for f in rec.run["faults"]] == ["camera"]
    # the robots ran to the end; the workstation flags the estimates after the camera stopped
    puma = rec.topics["rtp/puma/state"]
    assert (puma[-1]["sample_time_ns"] - rec.run["t0_ns"]) / 1e9 > 5.9
    frames = rec.topics["rtp/camera/frame"]
    assert 80 <= len(frames) <= 100  # about 3 s of frames, then none
    assert rec.run["failure"] == ""
