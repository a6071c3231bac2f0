"""What every emulated device process shares: its command line, the start/stop handshake, the real-time loop.

A device is a component with ``name``, ``period_ns``, ``start_time_ns``, ``end_time_ns`` and ``step(t_ns)`` (t on
the experiment's clock: 0 is the start of the measured run, negative during a robot's pre-roll). The same
component runs in the lockstep runtime (``rt_pipeline.rt.lockstep``) and, through ``run_realtime``, in its own
process:

1. build the component from the resolved config (JSON from the launcher), join the bus;
2. publish ``Health(state=READY)`` on ``rtp/<name>/health`` until the launcher's start command arrives on
   ``rtp/launcher/control`` with the run's ``t0_ns`` (CLOCK_MONOTONIC of the experiment's t = 0);
3. step on absolute deadlines ``t0 + k period`` (``PeriodicLoop``: missed periods are skipped and counted),
   publish loop health at 10 Hz, stop at the component's end time or on a stop command, exit 0.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

from rt_pipeline.rt.clock import RealClock
from rt_pipeline.rt.handshake import CONTROL_KEY, poll_control, wait_for_start
from rt_pipeline.rt.periodic import (
    LoopOptions,
    PeriodicLoop,
    configure_current_thread,
    freeze_heap,
    health_message,
    raise_helper_threads,
    release_free_memory,
)
from rt_pipeline.rt.stats import LoopStats
from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import ProcessState


class DeviceComponent(Protocol):
    name: str
    period_ns: int
    start_time_ns: int
    end_time_ns: int

    def step(self, t_ns: int) -> None: ...


def device_arguments(prog: str, serial: bool = False) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog)
    parser.add_argument("--config", required=True, help="resolved experiment config (JSON from the launcher)")
    parser.add_argument("--connect", required=True, action="append", help="zenoh endpoint, e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fifo", type=int, default=None, help="SCHED_FIFO priority for the loop, if permitted")
    if serial:
        parser.add_argument("--serial", required=True, help="pyserial URL of the velocity link's sending end")
    return parser


def read_config(path: str) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        print(f"cannot read the resolved config {path}: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def run_realtime(component: DeviceComponent, session, fifo_priority: int | None = None,
                 extra_step: Callable[[int], None] | None = None, peer_stale_s: float = 0.5,
                 trim_memory_every_s: float = 0.0) -> int:
    """Steps 2 and 3 of the module docstring; returns the process's exit status.

    The launcher sends a heartbeat at 10 Hz; a component with ``begin_controlled_stop(t_s)`` (the robots) that
    hears nothing for ``peer_stale_s`` brings its arm to a controlled stop and reports ``HELD`` in its health."""
    clock = RealClock()
    health = session.publisher(keys.health(component.name))
    control = session.subscribe_fifo(CONTROL_KEY, 64)
    stop = {"flag": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__("flag", True))
    freeze_heap()  # set-up is done: no full collection of its heap inside the loop
    t0_ns = wait_for_start(health, control, lambda: stop["flag"], clock.now_ns)
    if t0_ns is None:
        return 0
    seq = 1
    component.epoch_ns = t0_ns  # messages carry CLOCK_MONOTONIC: epoch + experiment time
    notes = configure_current_thread(LoopOptions(sched_fifo_priority=fifo_priority))
    if fifo_priority:  # its helper threads too, or the loop waits on them (priority inversion)
        notes += raise_helper_threads(max(1, fifo_priority - 1))
    for note in notes:
        print(f"{component.name}: {note}", file=sys.stderr)
    start_ns = t0_ns + component.start_time_ns
    while clock.now_ns() < start_ns - 150_000_000:  # until the loop starts, say every 100 ms that we are alive
        health.put(health_message(LoopStats(), seq, clock.now_ns(), ProcessState.READY).encode())
        seq += 1
        time.sleep(0.1)
    loop = PeriodicLoop(LoopOptions(period_ns=component.period_ns), clock, start_ns=start_ns)
    health_every = max(1, 100_000_000 // component.period_ns)  # 10 Hz: the launcher's hang watch
    trim_every = max(1, round(trim_memory_every_s * 1e9 / component.period_ns)) if trim_memory_every_s > 0 else 0
    end_ns = t0_ns + component.end_time_ns

    peer = {"last_ns": clock.now_ns(), "held": False}
    stale_ns = round(peer_stale_s * 1e9)

    def step(deadline: int) -> None:
        nonlocal seq
        component.step(deadline - t0_ns)
        if extra_step is not None:
            extra_step(deadline - t0_ns)
        if trim_every and loop.stats.ticks % trim_every == trim_every - 1:
            release_free_memory()
        if loop.stats.ticks % health_every == 0:
            state = ProcessState.HELD if peer["held"] else ProcessState.RUNNING
            health.put(health_message(loop.stats, seq, deadline, state).encode())
            seq += 1
            stop_now, heard = poll_control(control)
            if stop_now:
                stop["flag"] = True
            if heard:
                peer["last_ns"] = deadline
            elif deadline - peer["last_ns"] > stale_ns and not peer["held"] and \
                    hasattr(component, "begin_controlled_stop"):
                # the launcher (the run's supervisor) has gone silent: bring the arm to rest and hold it
                peer["held"] = True
                component.begin_controlled_stop(deadline - t0_ns)
                print(f"{component.name}: no word from the launcher for {(deadline - peer['last_ns']) / 1e9:.2f} s: "
                      "controlled stop, holding", file=sys.stderr, flush=True)

    loop.run(step, lambda: stop["flag"] or loop.next_deadline_ns > end_ns)
    if not stop["flag"] and hasattr(component, "finish"):
        component.finish()  # what is still due (the camera's backlog when the host was too slow): nothing lost
    health.put(health_message(loop.stats, seq, clock.now_ns(), ProcessState.STOPPING).encode())
    time.sleep(0.05)  # let the last messages leave
    print(device_stats_line(component, loop.stats), file=sys.stderr, flush=True)
    return 0


#: the first characters of the line a device prints on stderr (its log) when its loop ends
STATS_PREFIX = '{"device_stats"'


def device_stats_line(component: DeviceComponent, stats) -> str:
    """One JSON line: the loop's wake-up lateness and compute time (percentiles, us), ticks, missed periods,
    and whatever the component adds (``stats()``: e.g. the camera's render times). Read by ``rtp bench``."""
    out = {"name": component.name, "period_us": component.period_ns / 1e3, "ticks": stats.ticks,
           "missed": stats.missed, "overruns": stats.overruns, "lateness_us": stats.lateness_us.percentiles(),
           "compute_us": stats.compute_us.percentiles()}
    extra = getattr(component, "stats", None)
    if callable(extra):
        out.update(extra())
    return json.dumps({"device_stats": out})
