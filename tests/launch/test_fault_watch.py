"""The launcher's watch on a process whose health comes but whose loop does not advance: slow (noted, counted),
a fault of kind "slow" after SLOW_FACTOR hang timeouts (FIRST_TICK_SLOW_FACTOR in the loop's first tick), never
"hung" while its health comes; a silent one is judged by the silence rules alone. The watched "process" is this
test's own (running, never stopped), with short timeouts."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from rt_pipeline.launch.realtime import FIRST_TICK_SLOW_FACTOR, SLOW_FACTOR, _FaultWatch, _Process
from rt_pipeline.wire.messages import ProcessState

pytestmark = pytest.mark.realtime  # wall-clock timing: `make test` runs it alone

TIMEOUT_S = 0.05


class _Alive:
    """A Popen stand-in: running (``poll()`` None), the pid of this process (state R or S, never stopped)."""

    pid = os.getpid()

    def poll(self) -> None:
        return None


def _watch(tmp_path: Path) -> _FaultWatch:
    watch = _FaultWatch([_Process("cam", _Alive(), tmp_path / "cam.log")], hang_timeout_s=TIMEOUT_S)
    watch.watch_all()
    return watch


def _stall(watch: _FaultWatch, ticks: int, for_s: float) -> tuple[list[dict], float]:
    """Health every 10 ms with ``ticks`` standing still, until a fault or ``for_s``; (faults, seconds taken)."""
    start = time.monotonic()
    while time.monotonic() - start < for_s:
        watch.heard("cam", ProcessState.RUNNING, ticks)
        faults = watch.check()
        if faults:
            return faults, time.monotonic() - start
        time.sleep(0.01)
    return [], time.monotonic() - start


def test_a_loop_that_stands_still_while_its_health_comes_is_slow_then_a_fault(tmp_path):
    watch = _watch(tmp_path)
    watch.heard("cam", ProcessState.RUNNING, 0)
    watch.heard("cam", ProcessState.RUNNING, 5)  # the loop has ticked
    faults, took_s = _stall(watch, 5, 10 * SLOW_FACTOR * TIMEOUT_S)
    assert [f["kind"] for f in faults] == ["slow"] and not watch.hung
    assert SLOW_FACTOR * TIMEOUT_S <= took_s < 10 * SLOW_FACTOR * TIMEOUT_S
    assert watch.slow == {"cam": 1}
    assert "raise realtime.hang_timeout_s" in faults[0]["message"] and "CPU hogs" in faults[0]["message"]


def test_the_first_tick_has_the_longer_limit(tmp_path):
    watch = _watch(tmp_path)
    faults, took_s = _stall(watch, 0, 10 * FIRST_TICK_SLOW_FACTOR * TIMEOUT_S)  # no tick has ended yet
    assert [f["kind"] for f in faults] == ["slow"]
    assert FIRST_TICK_SLOW_FACTOR * TIMEOUT_S <= took_s < 10 * FIRST_TICK_SLOW_FACTOR * TIMEOUT_S


def test_an_advancing_loop_is_not_slow_and_a_silent_one_is_not_called_slow(tmp_path):
    watch = _watch(tmp_path)
    for ticks in range(40):  # 0.4 s of progress: eight timeouts
        watch.heard("cam", ProcessState.RUNNING, ticks)
        assert watch.check() == []
        time.sleep(0.01)
    assert watch.slow == {}
    time.sleep(3 * TIMEOUT_S)  # silent, runnable: not yet hung, and not judged slow either
    assert watch.check() == [] and watch.slow == {}


def test_a_remote_device_is_lost_after_a_timeout_once_its_loop_runs_and_has_longer_before(tmp_path):
    """A device on another host: its set-up after the start command (mlockall) may hold its health up; once it
    has said its loop runs, a timeout of silence is a cut link."""
    from rt_pipeline.launch.realtime import SILENT_FACTOR

    watch = _FaultWatch([], hang_timeout_s=TIMEOUT_S, remote=("two_link",))
    watch.watch_all()
    time.sleep(2 * TIMEOUT_S)
    assert watch.check() == []  # set-up: not yet lost
    time.sleep(SILENT_FACTOR * TIMEOUT_S)
    assert [f["kind"] for f in watch.check()] == ["lost"]

    watch = _FaultWatch([], hang_timeout_s=TIMEOUT_S, remote=("two_link",))
    watch.watch_all()
    watch.heard("two_link", ProcessState.RUNNING, 1)
    time.sleep(2 * TIMEOUT_S)
    faults = watch.check()
    assert [f["kind"] for f in faults] == ["lost"] and "link to its host is cut" in faults[0]["message"]
