"""A periodic loop on absolute monotonic deadlines, for the real-time runtime's 1 kHz and 30 Hz loops.

Deadlines sit on the grid ``t0 + k * period``. Each tick sleeps to its deadline (clock_nanosleep with
TIMER_ABSTIME), optionally wakes ``spin_ns`` early and spins the rest (worth it only under SCHED_FIFO: without
it spinning is the worst choice on contended cores), runs the step, and moves to the next deadline. After a
stall (a long step, or a wake-up a period or more late) it skips the periods it missed and counts them, so it
keeps its phase, hands the step the newest deadline and never runs a catch-up burst.

``HealthReporter`` sends the process's health at 10 Hz from a thread of its own, fed by the loop through plain
attributes, so a long tick never silences the process: the launcher tells a slow loop (health comes, its tick
count stands still) from a hung process (no health at all).

Thread set-up (``configure_current_thread``): timer slack 1 ns with prctl (the kernel's default slack of 50 us is
added to every plain sleep), SCHED_FIFO and CPU affinity when asked and permitted; what could not be done
is returned as one-line notes for the process to print.
"""

from __future__ import annotations

import ctypes
import gc
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from rt_pipeline.rt.clock import Clock, RealClock
from rt_pipeline.rt.handshake import poll_control
from rt_pipeline.rt.libc import libc
from rt_pipeline.rt.stats import LoopStats
from rt_pipeline.wire.messages import Health, ProcessState

PR_SET_TIMERSLACK = 29


@dataclass(frozen=True)
class LoopOptions:
    """period_ns: the loop period; spin_ns: wake this early and spin; sched_fifo_priority: 1..99 or None;
    cpu: pin to this CPU or None; timer_slack_ns: prctl timer slack (None leaves it)."""

    period_ns: int = 1_000_000
    spin_ns: int = 0
    sched_fifo_priority: int | None = None
    cpu: int | None = None
    timer_slack_ns: int | None = 1

    def __post_init__(self) -> None:
        if self.period_ns <= 0:
            raise ValueError(f"period_ns must be positive, got {self.period_ns}")
        if not 0 <= self.spin_ns < self.period_ns:
            raise ValueError(f"spin_ns must be in [0, period_ns), got {self.spin_ns}")
        if self.sched_fifo_priority is not None and not 1 <= self.sched_fifo_priority <= 99:
            raise ValueError(f"sched_fifo_priority must be 1..99, got {self.sched_fifo_priority}")


def configure_current_thread(options: LoopOptions) -> list[str]:
    """Apply timer slack, SCHED_FIFO and affinity to the calling thread; return notes on what was not done."""
    notes: list[str] = []
    if options.timer_slack_ns is not None:
        prctl = getattr(libc(), "prctl", None)
        if prctl is None:
            notes.append("timer slack not set (no prctl on this OS); wake-ups may be ~50 us late")
        elif prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(options.timer_slack_ns), 0, 0, 0) != 0:
            notes.append(f"timer slack not set (prctl errno {ctypes.get_errno()}); wake-ups may be ~50 us late")
    if options.cpu is not None:
        try:
            os.sched_setaffinity(0, {options.cpu})
        except (OSError, AttributeError) as exc:
            notes.append(f"CPU affinity {options.cpu} not set ({exc}); the loop may migrate between cores")
    if options.sched_fifo_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(options.sched_fifo_priority))
        except (OSError, AttributeError) as exc:
            notes.append(f"SCHED_FIFO {options.sched_fifo_priority} not permitted ({exc}); running SCHED_OTHER")
    return notes


def raise_helper_threads(priority: int) -> list[str]:
    """Put every other thread of this process (zenoh's I/O threads, a serial sender) at SCHED_FIFO ``priority``
    (Linux: /proc/self/task). A loop at SCHED_FIFO that hands messages to a helper thread at SCHED_OTHER waits
    whenever that helper is preempted by ordinary processes while it holds a lock or the GIL: a priority
    inversion, and on a loaded machine the cause of most missed periods. The helpers block in system calls
    between messages, so at real-time priority they cost nothing while idle. Returns notes on what was not done."""
    try:
        me = threading.get_native_id()
        tids = [int(t) for t in os.listdir("/proc/self/task") if int(t) != me]
    except (OSError, AttributeError):
        return ["helper threads not raised (no /proc/self/task)"]
    failed = 0
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError):
            failed += 1
    return [f"{failed} of {len(tids)} helper threads not raised to SCHED_FIFO {priority}"] if failed else []


def freeze_heap() -> None:
    """Collect once, then move every object alive now out of the collector's reach (``gc.freeze``).

    A real-time process calls this when its set-up is done, before its loop. After importing numpy, OpenCV,
    zenoh and numba a process holds over a hundred thousand objects that the cyclic collector would scan in each
    full collection: tens of milliseconds, that is tens of missed periods of a 1 kHz loop, a few times a minute.
    Objects made later are still collected as usual."""
    gc.collect()
    gc.freeze()


def release_free_memory() -> bool:
    """Hand the allocator's free pages back to the system (glibc ``malloc_trim(0)``); False where there is none.

    glibc keeps freed memory in its heaps, and after a burst (a stall's backlog, a resized frame) a process's RSS
    stays at its high-water mark, which a leak check cannot tell from a leak. A loop with time to spare (the
    camera, between frames) calls this every second or so; it takes well under a millisecond."""
    trim = getattr(libc(), "malloc_trim", None)  # glibc only
    return trim is not None and trim(0) >= 0


class PeriodicLoop:
    """Built once; ``wait()`` blocks until the next deadline and returns it; ``done(compute_start_ns)`` closes a
    tick. ``run(step, should_stop)`` is the usual driver: ``step(deadline_ns)`` is called once per period."""

    def __init__(self, options: LoopOptions, clock: Clock | None = None, start_ns: int | None = None) -> None:
        self.options = options
        self.clock = clock if clock is not None else RealClock()
        self.period_ns = options.period_ns
        now = self.clock.now_ns()
        self.next_deadline_ns = (now + self.period_ns) if start_ns is None else start_ns
        self.stats = LoopStats()
        self._spin = options.spin_ns

    def wait(self) -> int:
        """Sleep to the next deadline (spinning the last ``spin_ns``) and return the deadline the tick serves.

        Lateness (wake-up minus the deadline slept to) is recorded. A wake-up a period or more late skips the
        periods already past and counts them (``missed``): the tick serves the newest deadline not after the
        wake-up, so the step never works on a stale deadline."""
        deadline = self.next_deadline_ns
        clock = self.clock
        if self._spin:
            clock.sleep_until(deadline - self._spin)
            while clock.now_ns() < deadline:
                pass
        else:
            clock.sleep_until(deadline)
        woke = clock.now_ns()
        late = woke - deadline
        self.stats.lateness_us.add(late / 1000.0)
        if late >= self.period_ns:
            skipped = late // self.period_ns
            self.stats.missed += skipped
            deadline += skipped * self.period_ns
            self.next_deadline_ns = deadline
        return deadline

    def done(self, deadline_ns: int, compute_start_ns: int) -> None:
        """Account for the tick that started at its deadline; skip any periods already past."""
        now = self.clock.now_ns()
        stats = self.stats
        stats.ticks += 1
        compute = now - compute_start_ns
        stats.compute_us.add(compute / 1000.0)
        if compute > self.period_ns:
            stats.overruns += 1
        nxt = deadline_ns + self.period_ns
        if now >= nxt:  # a stall: skip to the first deadline still ahead, keep the phase
            skipped = (now - nxt) // self.period_ns + 1
            stats.missed += skipped
            nxt += skipped * self.period_ns
        self.next_deadline_ns = nxt

    def run(self, step: Callable[[int], object], should_stop: Callable[[], bool]) -> LoopStats:
        """Call ``step(deadline_ns)`` once per period until ``should_stop()``; return the statistics."""
        clock = self.clock
        while not should_stop():
            deadline = self.wait()
            start = clock.now_ns()
            step(deadline)
            self.done(deadline, start)
        return self.stats


def health_message(stats: LoopStats, seq: int, sample_time_ns: int, state: ProcessState) -> Health:
    """The loop's statistics as a ``Health`` message for ``rtp/<device>/health``."""
    t = _times(stats)
    return Health(seq=seq, sample_time_ns=sample_time_ns, state=state, ticks=stats.ticks, missed=stats.missed,
                  overruns=stats.overruns, lateness_p50_us=t[0], lateness_p99_us=t[1], lateness_max_us=t[2],
                  compute_p50_us=t[3], compute_p99_us=t[4], compute_max_us=t[5])


#: how often a running process reports its health (the launcher's hang watch)
HEALTH_PERIOD_NS = 100_000_000


def _times(stats: LoopStats) -> tuple[float, float, float, float, float, float]:
    """Lateness p50, p99, max and compute p50, p99, max (us) of ``stats``; 0 where there is no sample yet."""
    s = stats.summary()
    keys = ("lateness_p50_us", "lateness_p99_us", "lateness_max_us", "compute_p50_us", "compute_p99_us",
            "compute_max_us")
    return tuple(0.0 if s[k] != s[k] else float(s[k]) for k in keys)  # type: ignore[return-value]


class HealthReporter:
    """The process's ``Health`` on its health key every ``period_ns`` (10 Hz) from a daemon thread, and the
    launcher's commands read beside it: a long tick of the loop (a slow render, a stall) never silences the
    process, and the launcher tells a slow loop (health comes, ``ticks`` stands still) from a hung process
    (no health at all). The thread needs the GIL for a few microseconds per message; sleeps and OpenCV and numpy
    calls release it, so a loop busy in them does not hold it back.

    The loop feeds it through plain attributes and never waits on it: ``state``; ``stats``, whose ``ticks`` and
    ``overruns`` are read live; the lateness and compute percentiles, copied from ``stats`` when the loop calls
    ``refresh()`` (every 100 ms or so: read here they would hold the GIL against the loop for ~0.1 ms);
    ``missed()``, what the process reports as missed (default: ``stats.missed``). The thread sets, for the loop
    to read: ``stop_requested`` (a stop command came) and ``last_heard_ns`` (the newest heartbeat or start
    command; the creation time until then). ``on_publish(seq, now_ns)``, if given, runs in the thread after each
    message (the workstation's books). ``close(final_state)`` ends the thread and sends one last message."""

    def __init__(self, publisher, control=None, stats: LoopStats | None = None, *,
                 state: ProcessState = ProcessState.READY, seq: int = 1, period_ns: int = HEALTH_PERIOD_NS,
                 missed: Callable[[], int] | None = None, on_publish: Callable[[int, int], object] | None = None,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.publisher = publisher
        self.control = control
        self.stats = stats if stats is not None else LoopStats()
        self.state = state
        self.seq = seq
        self.period_ns = period_ns
        self.missed = missed if missed is not None else (lambda: self.stats.missed)
        self.on_publish = on_publish
        self.clock_ns = clock_ns
        self.stop_requested = False
        self.last_heard_ns = clock_ns()
        self.times = (0.0,) * 6
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name="health", daemon=True)

    def start(self) -> HealthReporter:
        self._thread.start()
        return self

    def refresh(self) -> None:
        """Copy the loop's lateness and compute percentiles into the next messages (called by the loop)."""
        self.times = _times(self.stats)

    def message(self, now_ns: int) -> Health:
        """The message that would go out now (its sequence number is the next one)."""
        s, t = self.stats, self.times
        return Health(seq=self.seq, sample_time_ns=now_ns, state=self.state, ticks=s.ticks, missed=self.missed(),
                      overruns=s.overruns, lateness_p50_us=t[0], lateness_p99_us=t[1], lateness_max_us=t[2],
                      compute_p50_us=t[3], compute_p99_us=t[4], compute_max_us=t[5])

    def publish(self) -> None:
        """Send one message now (the thread's work; from another thread only once the reporter is closed)."""
        now = self.clock_ns()
        self.publisher.put(self.message(now).encode())
        if self.on_publish is not None:
            self.on_publish(self.seq, now)
        self.seq += 1

    def poll_commands(self) -> None:
        """Take the launcher's waiting commands: a stop sets ``stop_requested``, a heartbeat ``last_heard_ns``."""
        if self.control is None:
            return
        stop, heard = poll_control(self.control)
        if stop:
            self.stop_requested = True
        if heard:
            self.last_heard_ns = self.clock_ns()

    def close(self, final_state: ProcessState | None = None, timeout_s: float = 2.0) -> None:
        """End the thread (waits for a message under way); with ``final_state``, send one last message in it."""
        self._closed.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        if final_state is not None:
            self.state = final_state
            self.publish()

    def _run(self) -> None:
        period = self.period_ns
        next_ns = self.clock_ns()
        while not self._closed.is_set():
            self.poll_commands()
            self.publish()
            now = self.clock_ns()
            next_ns += period
            if next_ns <= now:  # the thread was starved: the next grid point ahead, no burst of messages
                next_ns += ((now - next_ns) // period + 1) * period
            self._closed.wait((next_ns - now) / 1e9)
