"""Health from a thread of its own: it keeps coming while the loop is stuck in a long compute, carries the loop's
tick count (standing still while it is stuck), and carries the launcher's commands back. The launcher's watch
tells such a slow process from a hung (SIGSTOP) one. Real bus: explicit tcp/127.0.0.1 endpoints, multicast
scouting off (``BusConfig``'s defaults); the child process is started and ended by its PID."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time

import pytest

from rt_pipeline.io.bus import Bus, BusConfig, free_tcp_port
from rt_pipeline.launch.realtime import SLOW_FACTOR, _FaultWatch, _Process
from rt_pipeline.rt.handshake import CONTROL_KEY
from rt_pipeline.rt.periodic import HealthReporter, LoopOptions, PeriodicLoop
from rt_pipeline.wire.messages import Health, ProcessState, decode

pytestmark = pytest.mark.realtime  # wall-clock timing: `make test` runs it alone

KEY = "rtp/busy/health"


def _busy(seconds: float) -> None:
    """Pure Python for ``seconds``: the GIL is held, but for the interpreter's switch interval."""
    end = time.monotonic() + seconds
    x = 0
    while time.monotonic() < end:
        x += 1


def _drain(sub) -> list[Health]:
    out = []
    while (sample := sub.try_recv()) is not None:
        msg = decode(sample.payload.to_bytes())
        if isinstance(msg, Health):
            out.append(msg)
    return out


def _wait_for(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def test_health_keeps_coming_while_the_loop_is_stuck_in_a_long_compute():
    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    with Bus(BusConfig(listen=(hub,))) as launcher, Bus(BusConfig(connect=(hub,))) as process:
        health = launcher.subscribe_fifo(KEY, 4096)
        control = launcher.publisher(CONTROL_KEY)
        publisher = process.publisher(KEY)
        commands = process.subscribe_fifo(CONTROL_KEY, 64)
        assert process.wait_matched(publisher) and launcher.wait_matched(control)
        loop = PeriodicLoop(LoopOptions(period_ns=1_000_000))
        reporter = HealthReporter(publisher, commands, loop.stats, state=ProcessState.RUNNING).start()
        stuck: list[int] = []

        def step(_deadline: int) -> None:
            if loop.stats.ticks == 300:
                stuck.append(time.monotonic_ns())
                _busy(1.5)
                stuck.append(time.monotonic_ns())

        try:
            loop.run(step, lambda: loop.stats.ticks >= 600)
            heard_before = reporter.last_heard_ns
            control.put(b'{"command": "heartbeat"}')
            assert _wait_for(lambda: reporter.last_heard_ns > heard_before, 5.0)
            control.put(b'{"command": "stop"}')
            assert _wait_for(lambda: reporter.stop_requested, 5.0)
        finally:
            reporter.close(ProcessState.STOPPING)
        time.sleep(0.3)
        msgs = _drain(health)
    times = [m.sample_time_ns for m in msgs]
    assert max(b - a for a, b in itertools.pairwise(times)) < 1_000_000_000  # 10x the 100 ms period, at worst
    during = [m for m in msgs if stuck[0] + 200_000_000 < m.sample_time_ns < stuck[1]]
    assert len(during) >= 3  # about 13 while the loop was stuck (10 Hz)
    assert {m.ticks for m in during} == {300}  # the loop's tick count stands still: slow, not silent
    assert msgs[-1].state == ProcessState.STOPPING and msgs[-1].ticks >= 600
    assert [m.seq for m in msgs] == list(range(1, len(msgs) + 1))  # none lost, in order


CHILD = r"""
import sys, time
from rt_pipeline.io.bus import Bus, BusConfig
from rt_pipeline.rt.handshake import CONTROL_KEY
from rt_pipeline.rt.periodic import HealthReporter, LoopOptions, PeriodicLoop
from rt_pipeline.wire.messages import ProcessState
hub, key, compute_s = sys.argv[1], sys.argv[2], float(sys.argv[3])
bus = Bus(BusConfig(connect=(hub,)))
loop = PeriodicLoop(LoopOptions(period_ns=1_000_000))
reporter = HealthReporter(bus.publisher(key), bus.subscribe_fifo(CONTROL_KEY, 64), loop.stats,
                          state=ProcessState.RUNNING).start()
def step(_deadline):
    if loop.stats.ticks == 500:
        end = time.monotonic() + compute_s
        x = 0
        while time.monotonic() < end:
            x += 1
loop.run(step, lambda: reporter.stop_requested)
reporter.close(ProcessState.STOPPING)
bus.close()
"""


def _watch_until_fault(watch: _FaultWatch, health, name: str, timeout_s: float) -> list[dict]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for msg in _drain(health):
            watch.heard(name, msg.state, msg.ticks)
        faults = watch.check()
        if faults:
            return faults
        time.sleep(0.02)
    return []


@pytest.mark.slow
def test_the_launcher_tells_a_slow_loop_from_a_hung_process(tmp_path):
    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    timeout_s = 0.3
    with Bus(BusConfig(listen=(hub,))) as bus:
        health = bus.subscribe_fifo(KEY, 4096)
        control = bus.publisher(CONTROL_KEY)
        log = tmp_path / "busy.log"
        with log.open("w") as fh:
            proc = subprocess.Popen([sys.executable, "-c", CHILD, hub, KEY, "4.0"], stdout=fh,
                                    stderr=subprocess.STDOUT)
        try:
            first: list[Health] = []
            assert _wait_for(lambda: first.extend(_drain(health)) or first, 60.0), "no health from the child"
            watch = _FaultWatch([_Process("busy", proc, log)], hang_timeout_s=timeout_s)
            watch.watch_all()
            faults = _watch_until_fault(watch, health, "busy", 30.0)
            assert [f["kind"] for f in faults] == ["slow"], faults
            message = faults[0]["message"]
            assert "realtime.hang_timeout_s" in message and "CPU hogs" in message and "busy" in message
            assert watch.slow == {"busy": 1} and not watch.hung
            stalled_s = (faults[0]["detected_ns"] - watch.progress_ns["busy"]) / 1e9
            assert SLOW_FACTOR * timeout_s <= stalled_s < 10 * SLOW_FACTOR * timeout_s

            # the compute ends and the loop goes on; then the whole process is stopped: hung, not slow
            ticks: list[int] = []
            assert _wait_for(lambda: ticks.extend(m.ticks for m in _drain(health)) or (ticks and ticks[-1] > 600),
                             30.0)
            watch = _FaultWatch([_Process("busy", proc, log)], hang_timeout_s=timeout_s)
            watch.watch_all()
            assert _watch_until_fault(watch, health, "busy", 0.5) == []  # healthy
            os.kill(proc.pid, signal.SIGSTOP)
            sent_ns = time.monotonic_ns()
            faults = _watch_until_fault(watch, health, "busy", 30.0)
            assert [f["kind"] for f in faults] == ["hung"], faults
            assert "not responding" in faults[0]["message"] and "SIGSTOP" in faults[0]["message"]
            assert (faults[0]["detected_ns"] - sent_ns) / 1e9 < 10 * timeout_s
        finally:
            os.kill(proc.pid, signal.SIGCONT)
            control.put(b'{"command": "stop"}')
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait()
    assert proc.returncode == 0, log.read_text()
