"""Faults of the run itself, made from outside as a user or the host would make them, on `rtp run` started as a
command in a process group of its own: Ctrl-C to the whole group, the launcher killed or stopped, the recorder
killed, the disk full. Each ends the run within 2 s with a non-zero exit, and the recording keeps everything
before its last flush (at most 1 s before the fault) and the run's metadata."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rt_pipeline.io.recorder import read_recording

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

SET = "exp1_set4"
RECORDING = f"{SET}_realtime_seed0.mcap"
END_WITHIN_S = 2.0  # the bound for every fault of the run
FLUSH_S = 1.0  # the recorder's flush interval: at most this much before a fault may be lost


def _argv(pid: int) -> list[str]:
    """A process's command line ([] once it has gone)."""
    with contextlib.suppress(OSError):
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    return []


def _as_from_a_terminal() -> None:
    """SIGINT at its default, as in a job a terminal starts: a test run from a background job of a shell without
    job control inherits SIGINT ignored (POSIX), and so would the run, which Ctrl-C then could not stop."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class _Run:
    """`python -m rt_pipeline run SET` in a new session (its own process group), ended by its PIDs however the
    test goes."""

    def __init__(self, out: Path, duration_s: float = 12.0) -> None:
        self.out = out
        self.run_dir = out / RECORDING.removesuffix(".mcap")
        self.popen = subprocess.Popen(
            [sys.executable, "-m", "rt_pipeline", "run", SET, "--duration", str(duration_s), "--out", str(out),
             "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
            preexec_fn=_as_from_a_terminal)
        self.pgid = self.popen.pid
        self.stdout = self.stderr = ""
        self.left: list[str] = []  # what was still running when wait_group_gone gave up

    def group(self) -> list[int]:
        """PIDs of the run's process group still alive (zombies left out)."""
        out = []
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit():
                continue
            with contextlib.suppress(OSError, IndexError, ValueError):
                fields = (entry / "stat").read_text().rpartition(")")[2].split()
                if int(fields[2]) == self.pgid and fields[0] != "Z":
                    out.append(int(entry.name))
        return out

    def pid_of(self, module: str) -> int:
        for pid in self.group():
            if module in " ".join(_argv(pid)):
                return pid
        raise AssertionError(f"no {module} process in the run's group")

    def wait_running(self, after_s: float = 2.0, timeout_s: float = 90.0) -> None:
        """Until the robots' loops have run ``after_s`` (their health says RUNNING in the log dir's recording)."""
        deadline = time.monotonic() + timeout_s
        recording = self.out / RECORDING
        while time.monotonic() < deadline:
            assert self.popen.poll() is None, self.communicate()
            # the camera's frames are most of the file: 20 MB is about 2 s of the measured run
            if recording.exists() and recording.stat().st_size > 9e6 * after_s:
                return
            time.sleep(0.05)
        raise AssertionError("the run never got going")

    def wait_group_gone(self, timeout_s: float) -> float:
        """Seconds until every process of the group has gone (``timeout_s`` + 1 if some are still there: they
        are in ``left``, by module)."""
        start = time.monotonic()
        while time.monotonic() - start < timeout_s + 1.0:
            self.popen.poll()
            if not self.group():
                return time.monotonic() - start
            time.sleep(0.01)
        self.left = [" ".join(_argv(pid)[1:4]) or str(pid) for pid in self.group()]  # "-m rt_pipeline run"
        return timeout_s + 1.0

    def communicate(self) -> str:
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.stdout, self.stderr = self.popen.communicate(timeout=30)
        return self.stderr

    def end(self) -> None:
        for pid in self.group():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGCONT)
                os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.popen.communicate(timeout=10)


@pytest.fixture
def started(tmp_path):
    runs: list[_Run] = []

    def start(out: Path | None = None, duration_s: float = 12.0) -> _Run:
        runs.append(_Run(out or tmp_path, duration_s))
        return runs[-1]

    yield start
    for run in runs:
        run.end()


def _last_log_time_s(rec, topic: str) -> float:
    return max(rec.log_times[topic]) / 1e9


def test_ctrl_c_to_the_process_group_stops_every_process_within_2_s_with_the_recording_whole(started):
    run = started()
    run.wait_running()
    os.killpg(run.pgid, signal.SIGINT)  # what a terminal sends on Ctrl-C
    gone_s = run.wait_group_gone(END_WITHIN_S)
    stderr = run.communicate()
    assert gone_s < END_WITHIN_S, (gone_s, run.left, stderr)
    assert run.popen.returncode != 0
    assert "interrupted (Ctrl-C)" in stderr
    assert "Traceback" not in stderr, stderr
    for log in run.run_dir.glob("*.log"):
        assert "Traceback" not in log.read_text(), log
    rec = read_recording(run.out / RECORDING)
    assert rec.complete, rec.truncated
    assert rec.run["ended"] is True and "interrupted" in rec.run["failure"]
    assert rec.topics["rtp/puma/state"] and rec.topics["rtp/camera/frame"]


def test_a_killed_launchers_processes_stop_within_1_s_and_the_file_keeps_its_metadata(started):
    run = started()
    run.wait_running()
    killed_ns = time.monotonic_ns()
    os.kill(run.popen.pid, signal.SIGKILL)
    gone_s = run.wait_group_gone(1.0)
    assert gone_s < 1.0, (gone_s, run.group())
    rec = read_recording(run.out / RECORDING)
    # the writer finished the file when the launcher's pipe closed; the run's facts are those of its start
    assert rec.run["mode"] == "realtime" and rec.run["ended"] is False
    assert rec.config["experiment"]["id"] == SET
    assert _last_log_time_s(rec, "rtp/puma/state") > killed_ns / 1e9 - FLUSH_S
    logs = {log.stem: log.read_text() for log in run.run_dir.glob("*.log")}
    assert all(logs[name] for name in ("puma", "two_link", "camera")), "the process logs were not flushed"


def test_a_stopped_launcher_ends_the_run_with_a_verdict_that_says_so(started):
    run = started()
    run.wait_running()
    os.kill(run.popen.pid, signal.SIGSTOP)
    time.sleep(2.0)
    os.kill(run.popen.pid, signal.SIGCONT)
    gone_s = run.wait_group_gone(END_WITHIN_S)
    stderr = run.communicate()
    assert gone_s < END_WITHIN_S, (gone_s, run.left, stderr)
    assert run.popen.returncode != 0
    assert "stalled" in stderr or "held" in stderr, stderr
    rec = read_recording(run.out / RECORDING)
    assert rec.complete
    assert {f["kind"] for f in rec.run["faults"]} & {"stalled", "held"}
    assert rec.run["failure"]


def test_a_killed_recorder_ends_the_run_at_once_with_one_line(started):
    run = started()
    run.wait_running()
    recorder = run.pid_of("rt_pipeline.io.recorder")
    killed_ns = time.monotonic_ns()
    os.kill(recorder, signal.SIGKILL)
    gone_s = run.wait_group_gone(END_WITHIN_S)
    stderr = run.communicate()
    assert gone_s < END_WITHIN_S, (gone_s, run.left, stderr)
    assert run.popen.returncode != 0
    assert "Traceback" not in stderr, stderr
    lines = [line for line in stderr.splitlines() if line.startswith("rtp run: the recorder")]
    assert len(lines) == 1 and "killed by signal 9" in lines[0], stderr
    rec = read_recording(run.out / RECORDING)  # cut where the writer died: readable up to its last flush
    assert rec.config["experiment"]["id"] == SET
    assert _last_log_time_s(rec, "rtp/puma/state") > killed_ns / 1e9 - FLUSH_S - 0.5
    assert (run.run_dir / "run.json").exists()  # the run's facts beside the file that could not take them


@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("mount"), reason="mounting a tmpfs needs root")
def test_a_full_disk_fails_the_run_and_keeps_the_file_readable_to_its_last_flush(started, tmp_path):
    disk = tmp_path / "small_disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=40m", "tmpfs", str(disk)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.decode().strip()}")
    try:
        run = started(disk)
        run.wait_group_gone(90.0)
        gone = time.time()
        stderr = run.communicate()
        full = (disk / RECORDING).stat().st_mtime  # the recorder's last write: the disk was full after it
        assert gone - full < END_WITHIN_S, (gone - full, stderr)
        assert run.popen.returncode != 0
        assert "No space left on device" in stderr, stderr
        rec = read_recording(disk / RECORDING)
        assert rec.config["experiment"]["id"] == SET
        assert len(rec.topics["rtp/camera/frame"]) > 60, "less than 2 s of frames readable of a 40 MB disk"
        assert rec.topics["rtp/puma/state"] and rec.topics["rtp/observer/estimate"]
    finally:
        run.end()
        subprocess.run(["umount", "-l", str(disk)], check=False)
