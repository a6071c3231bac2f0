"""What every emulated device process shares: its command line, the start/stop handshake, the real-time loop.

A device is a component with ``name``, ``period_ns``, ``start_time_ns``, ``end_time_ns`` and ``step(t_ns)`` (t on
the experiment's clock: 0 is the start of the measured run, negative during a robot's pre-roll). The same
component runs in the lockstep runtime (``rt_pipeline.rt.lockstep``) and, through ``run_realtime``, in its own
process:

1. build the component from the resolved config (JSON from the launcher), join the bus;
2. publish ``Health(state=READY)`` on ``rtp/<name>/health`` until the launcher's start command arrives on
   ``rtp/launcher/control`` with the run's ``t0_ns`` (CLOCK_MONOTONIC of the experiment's t = 0);
3. step on absolute deadlines ``t0 + k period`` (``PeriodicLoop``: missed periods are skipped and counted,
   never worked off in a burst), stop at the component's end time, on a stop command, on SIGTERM or SIGINT, or
   when the launcher that started the process dies (``end_with_launcher``), exit 0.

From the start command on, health goes out at 10 Hz from a thread of its own (``HealthReporter``), which also
reads the launcher's commands: a long tick delays the loop's tick count, never the health itself.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from hw_emulators.control.station import MAX_HELD_STEPS
from hw_emulators.devices.transport import DeviceSession
from rt_pipeline.rt.clock import RealClock
from rt_pipeline.rt.handshake import CONTROL_KEY, ControlChannel, control_key, wait_for_start
from rt_pipeline.rt.host import CpuLatencyRequest, end_with_launcher, lock_memory
from rt_pipeline.rt.periodic import (
    HEALTH_PERIOD_NS,
    HealthReporter,
    LoopOptions,
    PeriodicLoop,
    configure_current_thread,
    freeze_heap,
    raise_helper_threads,
    release_free_memory,
)
from rt_pipeline.rt.stats import LoopStats
from rt_pipeline.rt.zenoh_config import open_error
from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import ProcessState


class DeviceComponent(Protocol):
    """A device as ``run_realtime`` drives it. Optional members: ``epoch_ns`` (set to t0 before the loop),
    ``idle()`` (every 50 ms while the loop has not started: the camera takes in its poses),
    ``begin_controlled_stop(t_ns)`` (the robots), ``finish()`` (after a loop that ran to its end), ``flush()``
    (after the loop however it ended: what the component still holds, the robots' batched samples), ``stats()``
    (added to the final statistics line), and ``dropped``: the work items the component dropped because it fell
    behind (the camera's frames, one per period); where it counts them they are what the process reports as
    missed, otherwise the loop's skipped periods are."""

    name: str
    period_ns: int
    start_time_ns: int
    end_time_ns: int

    def step(self, t_ns: int) -> None: ...


def device_arguments(prog: str, serial: bool = False) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog)
    parser.add_argument("--config", required=True, help="the run's resolved config: RUN_DIR/config.json, which "
                        "rtp run writes and names at start")
    parser.add_argument("--connect", required=True, action="append", help="zenoh endpoint, e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fifo", type=int, default=None, help="SCHED_FIFO priority for the loop, if permitted "
                        "(default: the config's realtime.fifo_priority, or camera_fifo_priority for the camera)")
    parser.add_argument("--control-key", default=None, metavar="FILE", help="the run's control key (RUN_DIR/"
                        "control.key): only commands signed with it are taken (default: the key the launcher "
                        "hands its processes; none for a device started by hand, which then takes any command)")
    parser.add_argument("--clock-offset-ns", type=int, default=0, metavar="N", help="the run's clock less this "
                        "host's CLOCK_MONOTONIC, in ns (rtp node measures it; default 0: the run's host or one "
                        "sharing its clock)")
    parser.add_argument("--zenoh-config", default=None, metavar="FILE", help="a zenoh config file to join the "
                        "bus with: in a secured run (bus.security) the device's role file, RUN_DIR/security/"
                        "<device>.json5 (default: the open bus)")
    if serial:
        parser.add_argument("--serial", required=True, help="pyserial URL of the velocity link's sending end")
    return parser


def fifo_priority(args: argparse.Namespace, config: dict, key: str = "fifo_priority") -> int | None:
    """``--fifo`` when given, else ``realtime.<key>`` of the config (0: normal scheduling), as the launcher would
    pass it: a device started by hand runs its loop as one started by ``rtp run``."""
    if args.fifo is not None:
        return args.fifo
    return int(config.get("realtime", {}).get(key, 0)) or None


def join_bus(args: argparse.Namespace, prog: str) -> DeviceSession:
    """The device's session on the run's bus from ``--connect`` and ``--zenoh-config``; a session zenoh refuses
    (a wrong password, no router at the endpoint, a bad file) is one line on stderr and exit status 2."""
    try:
        return DeviceSession(tuple(args.connect), zenoh_config_file=args.zenoh_config)
    except Exception as exc:  # zenoh.ZError or ConfigError: both say what was refused
        print(f"{prog}: {open_error(tuple(args.connect), exc)}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None


def read_config(path: str) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        print(f"cannot read the resolved config {path}: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def run_realtime(component: DeviceComponent, session, fifo_priority: int | None = None,
                 extra_step: Callable[[int], None] | None = None, peer_stale_s: float = 0.5,
                 trim_memory_every_s: float = 0.0, host: HostOptions | None = None,
                 control_key_file: str | None = None, clock_offset_ns: int = 0) -> int:
    """Steps 2 and 3 of the module docstring; returns the process's exit status.

    The launcher sends a heartbeat at 10 Hz; a component with ``begin_controlled_stop(t_s)`` (the robots) that
    hears nothing for ``peer_stale_s`` brings its arm to a controlled stop and reports ``HELD`` in its health.
    ``host``: the real-time set-up of the process for its loop (``HostOptions``; none by default).
    ``control_key_file``: the run's control key (``rt_pipeline.rt.handshake``; default: the launcher's, from the
    environment): commands not signed with it are counted (``control_refused``) and ignored.
    ``clock_offset_ns``: the run's clock less this host's: the loop runs on this host's clock from the start
    command's t0 less the offset, and the messages carry the run's time base (epoch t0 + experiment time)."""
    clock = RealClock()
    health = session.publisher(keys.health(component.name))
    control = ControlChannel(session.subscribe_fifo(CONTROL_KEY, 64), control_key(control_key_file))
    stop = {"flag": False}
    for sig in (signal.SIGTERM, signal.SIGINT):  # Ctrl-C to the run's process group, or the launcher's end
        signal.signal(sig, lambda *_: stop.__setitem__("flag", True))
    end_with_launcher()
    freeze_heap()  # set-up is done: no full collection of its heap inside the loop
    t0_ns = wait_for_start(health, control, lambda: stop["flag"], clock.now_ns)
    if t0_ns is None:
        return 0
    component.epoch_ns = t0_ns  # messages carry the run's CLOCK_MONOTONIC: epoch + experiment time
    if hasattr(component, "clock_offset_ns"):
        component.clock_offset_ns = clock_offset_ns
    t0_ns -= clock_offset_ns  # t = 0 on this host's clock, which the loop sleeps on
    loop = PeriodicLoop(LoopOptions(period_ns=component.period_ns), clock, start_ns=t0_ns + component.start_time_ns)
    reporter = HealthReporter(health, control, loop.stats, missed=missed_count(component, loop.stats)).start()

    def stopping() -> bool:
        return stop["flag"] or reporter.stop_requested

    latency = CpuLatencyRequest(host.cpu_latency_us if host is not None else -1)
    try:
        _configure_threads(component.name, fifo_priority)  # after the reporter starts: it is raised as well
        notes = [latency.note] if latency.note else []
        if host is not None and host.lock_memory:
            notes += lock_memory()
        for note in notes:
            print(f"{component.name}: {note}", file=sys.stderr)
        _wait_until(clock, loop.next_deadline_ns - component.period_ns, stopping,  # READY until the loop starts
                    getattr(component, "idle", None))
        reporter.state = ProcessState.RUNNING
        step = _loop_step(component, loop, reporter, t0_ns, extra_step, peer_stale_s, trim_memory_every_s)
        end_ns = t0_ns + component.end_time_ns
        loop.run(step, lambda: stopping() or loop.next_deadline_ns > end_ns)
        if not stopping() and hasattr(component, "finish"):
            component.finish()  # the loop ran to its end: what is still due (at most one camera frame)
    finally:
        if hasattr(component, "flush"):
            component.flush()  # the robots' samples still held in a batch
        latency.close()
        reporter.refresh()
        reporter.close(ProcessState.STOPPING)
    outbox = getattr(session, "outbox", None)  # a DeviceSession's: what the loop handed on goes out first
    unsent = outbox.close() if outbox is not None else 0
    time.sleep(0.05)  # let the last messages leave
    print(device_stats_line(component, loop.stats, control_refused=control.refused,
                            outbox_dropped=(outbox.dropped + unsent) if outbox is not None else 0),
          file=sys.stderr, flush=True)
    return 0


class LateTicks:
    """The control ticks a robot runs when its loop wakes at t_ns (``realtime.late_ticks``).

    ``replay``: first the periods the loop missed since its last tick, each at the time it was due, then t_ns,
    so that the simulated arm and its 1 kHz streams are functions of the experiment time alone, however late the
    host woke the loop (the controller ran late, the plant did not notice); ``hold``: t_ns alone, and the station
    holds the last torque through the missed periods, as a drive's DAC does, so the arm's path depends on the
    host's timing. A stall of ``MAX_HELD_STEPS`` periods or more is a fault either way: the periods are held."""

    def __init__(self, mode: str, period_ns: int) -> None:
        if mode not in ("replay", "hold"):
            raise ValueError(f"realtime.late_ticks must be 'replay' or 'hold', got {mode!r}")
        self.replay = mode == "replay"
        self.period_ns = period_ns
        self.last_ns: int | None = None
        self.replayed = 0  # missed periods run late (replay)

    @classmethod
    def from_config(cls, config: Mapping, period_ns: int) -> LateTicks:
        return cls(str(config.get("realtime", {}).get("late_ticks", "replay")), period_ns)

    def missed(self, t_ns: int) -> int:
        """How many missed periods to run before the tick at t_ns (0 on time, and always with ``hold``): the
        caller runs t_ns - k period for k = n .. 1, then t_ns."""
        n = 0
        if self.replay and self.last_ns is not None:
            n = (t_ns - self.last_ns) // self.period_ns - 1
            if not 0 < n < MAX_HELD_STEPS:
                n = 0
            self.replayed += n
        self.last_ns = t_ns
        return n


class ReplayingTicks:
    """Mixin of a robot device with ``late_ticks`` (``LateTicks``), ``period_ns`` and ``_tick(t_ns)``: ``step``
    runs the periods its loop missed, where they are replayed, then the tick at t_ns."""

    late_ticks: LateTicks
    period_ns: int

    def _tick(self, t_ns: int) -> None: ...

    def step(self, t_ns: int) -> None:
        """The loop's tick at experiment time t_ns, after the missed periods ``late_ticks`` replays."""
        missed = self.late_ticks.missed(t_ns)
        while missed:  # no allocation on the tick's usual path
            self._tick(t_ns - missed * self.period_ns)
            missed -= 1
        self._tick(t_ns)


@dataclass(frozen=True)
class HostOptions:
    """A device process's real-time set-up (``rt_pipeline.rt.host``): the PM QoS CPU latency held for the loop
    (-1: none) and ``mlockall``."""

    cpu_latency_us: int = -1
    lock_memory: bool = False

    @classmethod
    def from_config(cls, config: Mapping, robot: bool) -> HostOptions:
        """``realtime.cpu_latency_us`` and, for a robot's process, ``realtime.lock_memory`` of a resolved config."""
        rt = config.get("realtime", {})
        return cls(int(rt.get("cpu_latency_us", 0)), robot and bool(rt.get("lock_memory", True)))


def missed_count(component: DeviceComponent, stats: LoopStats) -> Callable[[], int]:
    """What the process reports as missed: the component's ``dropped`` where it counts them, else the loop's
    skipped periods (``DeviceComponent``)."""
    if hasattr(component, "dropped"):
        return lambda: component.dropped
    return lambda: stats.missed


def _configure_threads(name: str, fifo_priority: int | None) -> None:
    """SCHED_FIFO and timer slack for the calling (loop) thread, the helper threads one priority below; notes on
    stderr for what was not permitted."""
    notes = configure_current_thread(LoopOptions(sched_fifo_priority=fifo_priority))
    if fifo_priority:  # its helper threads too, or the loop waits on them (priority inversion)
        notes += raise_helper_threads(max(1, fifo_priority - 1))
    for note in notes:
        print(f"{name}: {note}", file=sys.stderr)


def _wait_until(clock: RealClock, t_ns: int, should_stop: Callable[[], bool],
                idle: Callable[[], object] | None = None) -> None:
    """Sleep until ``t_ns`` in steps of at most 50 ms, calling ``idle()`` after each, returning early once
    ``should_stop()``."""
    while not should_stop() and (left := t_ns - clock.now_ns()) > 0:
        time.sleep(min(left, 50_000_000) / 1e9)
        if idle is not None:
            idle()


def _loop_step(component: DeviceComponent, loop: PeriodicLoop, reporter: HealthReporter, t0_ns: int,
               extra_step: Callable[[int], None] | None, peer_stale_s: float,
               trim_memory_every_s: float) -> Callable[[int], None]:
    """The loop's step: the component's own, then every 100 ms the health's percentiles and the peer check (a
    robot whose launcher has gone silent for ``peer_stale_s`` brings its arm to rest and reports HELD), and
    every ``trim_memory_every_s`` (0: never) the allocator's free pages handed back."""
    period = component.period_ns
    health_every = max(1, HEALTH_PERIOD_NS // period)
    trim_every = max(1, round(trim_memory_every_s * 1e9 / period)) if trim_memory_every_s > 0 else 0
    stale_ns = round(peer_stale_s * 1e9)
    can_hold = hasattr(component, "begin_controlled_stop")
    stats = loop.stats

    def step(deadline: int) -> None:
        component.step(deadline - t0_ns)
        if extra_step is not None:
            extra_step(deadline - t0_ns)
        if trim_every and stats.ticks % trim_every == trim_every - 1:
            release_free_memory()
        if stats.ticks % health_every == 0:
            reporter.refresh()
            silent_ns = deadline - reporter.last_heard_ns
            if can_hold and silent_ns > stale_ns and reporter.state != ProcessState.HELD:
                # the launcher (the run's supervisor) has gone silent: bring the arm to rest and hold it
                component.begin_controlled_stop(deadline - t0_ns)
                reporter.state = ProcessState.HELD
                print(f"{component.name}: no word from the launcher for {silent_ns / 1e9:.2f} s: "
                      "controlled stop, holding", file=sys.stderr, flush=True)

    return step


#: the first characters of the line a device prints on stderr (its log) when its loop ends
STATS_PREFIX = '{"device_stats"'


def device_stats_line(component: DeviceComponent, stats: LoopStats, control_refused: int = 0,
                      outbox_dropped: int = 0) -> str:
    """One JSON line: the loop's wake-up lateness and compute time (percentiles, us), ticks, missed (as in its
    health: ``missed_count``), the loop's skipped periods, the commands refused (not signed with the run's
    control key), the payloads of BLOCK streams the network did not take (``outbox_dropped``: dropped from a
    full outbox or left unsent at the end, ``transport.Outbox``), and whatever the component adds (``stats()``:
    e.g. the camera's render times). Read by ``rtp bench`` and the launcher."""
    out = {"name": component.name, "period_us": component.period_ns / 1e3, "ticks": stats.ticks,
           "missed": missed_count(component, stats)(), "missed_periods": stats.missed, "overruns": stats.overruns,
           "lateness_us": stats.lateness_us.percentiles(), "compute_us": stats.compute_us.percentiles(),
           "control_refused": control_refused, "outbox_dropped": outbox_dropped}
    extra = getattr(component, "stats", None)
    if callable(extra):
        out.update(extra())
    return json.dumps({"device_stats": out})
