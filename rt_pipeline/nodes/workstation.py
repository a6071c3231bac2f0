"""The main workstation (the thesis's Windows laptop): grab, track, convert, integrate the estimator, publish.

Per frame (Section 5.1): track the marker (``MarkerTracker``: KLT with re-anchoring), convert the pixel to
normalised coordinates with the *configured* Kc (the calibrated one, not the camera's true intrinsics), take the
camera velocity from the serial link's samples interpolated to the frame's exposure time (``VelocityBuffer``;
with ``link.sample_clock = "arrival"`` each sample's time is first placed on this machine's clock from its
arrival, ``rt.arrival_clock``, so the robot PC's clock need not be synchronised with it),
run the estimator from the previous frame to this one (``FrameEstimation``), and publish the estimate on
``rtp/observer/estimate``. Received velocities are re-published on ``rtp/workstation/velocity`` (with their
placed times) so that the recorder logs them as used beside the PUMA's own copy.

The node has no maths of its own; it wires its inputs (``rt_pipeline.nodes.inputs``) to ``rt_pipeline.core``.
``Workstation.step(t_ns)`` polls the inputs (the lockstep runtime's tick, or the process's loop in ``run``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2

from rt_pipeline.core.observers.interface import Estimator, ObserverStatus
from rt_pipeline.core.observers.velocity_buffer import VelocityBuffer
from rt_pipeline.errors import UserError
from rt_pipeline.experiment.config import ExperimentConfig, ObserverOptions, config_from_dict
from rt_pipeline.experiment.estimators import make_estimator
from rt_pipeline.experiment.tracking import TrackingNotices, make_tracker
from rt_pipeline.io.bus import Bus, BusConfig
from rt_pipeline.io.serial_link import SerialReader
from rt_pipeline.nodes.inputs import FrameRecord, ReaderVelocities, frame_input
from rt_pipeline.rt.arrival_clock import ArrivalClock
from rt_pipeline.rt.handshake import CONTROL_KEY, ControlChannel, control_key, wait_for_start
from rt_pipeline.rt.host import end_with_launcher
from rt_pipeline.rt.periodic import HealthReporter, freeze_heap, release_free_memory
from rt_pipeline.rt.stats import LoopStats
from rt_pipeline.rt.zenoh_config import open_error
from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import CameraVelocity, Estimate, ProcessState, WorkstationStatus
from rt_pipeline.wire.velocity_frame import FRAME_SIZE, wire_time_ns

#: per-frame samples kept for statistics (30 Hz: 55 minutes)
STAT_SAMPLES = 100_000
#: frames waiting for their velocity sample beyond this are processed anyway (a clock that does not advance)
MAX_PENDING_FRAMES = 32
#: the module a real-time run starts as the workstation's process
MODULE = "rt_pipeline.nodes.workstation"


@dataclass
class WorkstationCounters:
    frames: int = 0
    tracked: int = 0
    lost: int = 0
    estimates: int = 0
    velocities: int = 0
    velocities_out_of_order: int = 0  # samples not after the newest one in time: not used
    velocities_off_clock: int = 0  # samples stamped far off (arrival clock: unplaceable; sender: the window)
    stale_frames: int = 0  # frames whose velocity source was stale (flagged)
    stale_episodes: int = 0  # the source went stale after having worked
    recoveries: int = 0  # ... and came back
    held_frames: int = 0  # frames whose estimate was held (on_stale_velocity = "hold")
    restarts: int = 0  # restarts from the held depth after a hold or a long measurement gap
    observer_errors: int = 0
    # the newest STAT_SAMPLES per-frame timings (bounded: a long run's memory stays flat)
    track_us: deque = field(default_factory=lambda: deque(maxlen=STAT_SAMPLES))
    observer_us: deque = field(default_factory=lambda: deque(maxlen=STAT_SAMPLES))
    serial_us: deque = field(default_factory=lambda: deque(maxlen=STAT_SAMPLES))  # sample time -> decoded here

    def books(self) -> dict[str, int]:
        """The counts (no samples)."""
        return {k: v for k, v in dataclasses.asdict(self).items() if isinstance(v, int)}

    def status(self, seq: int, t_ns: int) -> WorkstationStatus:
        """The counts as the bus message."""
        return WorkstationStatus(seq=seq, sample_time_ns=t_ns, frames=self.frames, tracked=self.tracked,
                                 lost=self.lost, estimates=self.estimates, velocities=self.velocities,
                                 stale_frames=self.stale_frames, held_frames=self.held_frames,
                                 restarts=self.restarts, observer_errors=self.observer_errors)


class FrameEstimation:
    """The estimator driven frame by frame by the workstation's rules, with the velocity samples it has taken in.

    Per frame at exposure time t (``estimate``): the velocity source is stale when no sample lies within
    ``velocity_stale_s`` before t. On a tracked frame the first one starts the estimator at
    ``initial_depth_m``; one whose source is stale is held (``on_stale_velocity = "hold"``: the estimate freezes,
    and the estimator restarts from it when the velocities are back); after a hold, or more than
    ``max_measurement_gap_s`` since the last update, the estimator restarts from its held depth; otherwise it is
    updated with u(t) interpolated from the samples. Returns the status and the estimate's flags.
    """

    def __init__(self, estimator: Estimator, options: ObserverOptions, counters: WorkstationCounters) -> None:
        self.estimator = estimator
        self.options = options
        self.counters = counters
        self.velocity = VelocityBuffer()
        self.t_first_ns: int | None = None
        self._last_update_ns = 0
        self._restart = False
        self._stale = False
        self._stale_ns = options.velocity_stale_s * 1e9
        self._gap_ns = options.max_measurement_gap_s * 1e9
        self._hold = options.on_stale_velocity == "hold"

    def add_velocity(self, sample: CameraVelocity) -> None:
        if not self.velocity.add(sample.sample_time_ns, (*sample.v_c, *sample.omega)):
            self.counters.velocities_out_of_order += 1
        self.counters.velocities += 1

    def _velocity_stale(self, t_frame_ns: int) -> bool:
        """No velocity sample within ``velocity_stale_s`` before the frame; counts episodes and recoveries."""
        c = self.counters
        age = self.velocity.age_ns(t_frame_ns)
        stale = age is None or age > self._stale_ns
        if stale and not self._stale and c.velocities:
            c.stale_episodes += 1
        elif not stale and self._stale:
            c.recoveries += 1
        self._stale = stale
        return stale

    def estimate(self, t_frame_ns: int, y: Sequence[float] | None) -> tuple[int, int]:
        """(status, flags) for the frame at ``t_frame_ns``; y: its normalised coordinates, None if not tracked."""
        c = self.counters
        flags = 0
        stale = self._velocity_stale(t_frame_ns)
        if stale:
            flags |= Estimate.FLAG_VELOCITY_STALE
            c.stale_frames += 1
        if y is None:
            flags |= Estimate.FLAG_NO_MEASUREMENT
            return (int(ObserverStatus.NOT_INITIALISED) if self.t_first_ns is None else 0), flags
        est = self.estimator
        start = time.perf_counter_ns()
        t_rel = 0.0 if self.t_first_ns is None else (t_frame_ns - self.t_first_ns) / 1e9
        held = stale and self._hold
        if self.t_first_ns is None:
            self.t_first_ns = t_frame_ns
            est.reset(0.0, y, 1.0 / self.options.initial_depth_m)
            status = int(ObserverStatus.OK)
        elif held:
            self._restart = True  # the estimate is held; integration resumes from it when velocities return
            c.held_frames += 1
            flags |= Estimate.FLAG_HELD
            status = int(ObserverStatus.OK)
        elif self._restart or t_frame_ns - self._last_update_ns > self._gap_ns:
            # after a hold, or a gap too long to interpolate y across: restart from the held depth
            est.reset(t_rel, y, est.x_hat[2])
            self._restart = False
            c.restarts += 1
            flags |= Estimate.FLAG_RESTARTED
            status = int(ObserverStatus.OK)
        else:
            status = int(est.update(t_rel, y, self.velocity.callable_s(self.t_first_ns)))
            if status < 0:
                c.observer_errors += 1
            if status == ObserverStatus.DEPTH_CLAMPED:
                flags |= Estimate.FLAG_DEPTH_CLAMPED
        if not held:
            self._last_update_ns = t_frame_ns
        c.observer_us.append((time.perf_counter_ns() - start) / 1e3)
        return status, flags


class Workstation:
    """Build once with the config, the estimator, the bus and two inputs; ``step`` polls and processes."""

    name = "workstation"

    def __init__(self, cfg: ExperimentConfig, estimator: Estimator, bus, frames, velocities,
                 period_ns: int = 1_000_000, clock_ns: Callable[[], int] = time.monotonic_ns,
                 log: Callable[[str], None] | None = None) -> None:
        """``log`` takes the tracking's lines (`TrackingNotices`: the target first found; not found or lost, for
        loss episodes 1, 10, 100, ...); by default each is printed on stderr."""
        self.cfg = cfg
        self.period_ns = period_ns
        self.start_time_ns = 0
        self.end_time_ns = round((cfg.experiment.duration_s + 2.0) * 1e9)  # past the robots, to drain the link
        self.tracker = make_tracker(cfg)  # tracker.mode: the printed marker, or a corner of the user's target
        self.notices = TrackingNotices(cfg)
        self._log = log if log is not None else lambda line: print(line, file=sys.stderr, flush=True)
        self.counters = WorkstationCounters()
        self.estimation = FrameEstimation(estimator, cfg.observer, self.counters)
        self.estimator = estimator
        self._pending: deque[FrameRecord] = deque()
        self._wait_ns = round(cfg.observer.velocity_wait_s * 1e9)
        self.frames = frames
        self.velocities = velocities
        self.clock_ns = clock_ns
        # link.sample_clock "arrival": the sender's stamps placed on this clock (no clock sync with the robot PC),
        # counting a frame's wire time where the line takes it (link.paced)
        wire_ns = wire_time_ns(FRAME_SIZE, cfg.link.baudrate) if cfg.link.paced else 0
        self.arrival_clock = ArrivalClock(wire_ns) if cfg.link.sample_clock == "arrival" else None
        self._sender_window_ns = round(cfg.link.sender_clock_window_s * 1e9)
        self.estimate_pub = bus.publisher(keys.ESTIMATE)
        self.velocity_pub = bus.publisher(keys.WORKSTATION_VELOCITY)
        # (t, pixel, x_hat, position, quality, status) of the newest frames (all of a run of an hour or less)
        self.results: deque[tuple[int, tuple, tuple, tuple, int, int]] = deque(maxlen=STAT_SAMPLES)

    def step(self, t_ns: int) -> None:
        for sample, received in self.velocities.poll():
            self.counters.serial_us.append((received - sample.sample_time_ns) / 1e3)  # the sender's stamp
            if self.arrival_clock is not None:
                placed = self.arrival_clock.place(sample.sample_time_ns, received)
                if placed is None:  # stamped far off the stream's clock: a stray frame, not used
                    self.counters.velocities_off_clock += 1
                    continue
                sample = dataclasses.replace(sample, sample_time_ns=placed)
            elif abs(received - sample.sample_time_ns) > self._sender_window_ns:  # "sender": its stamp is our clock
                self.counters.velocities_off_clock += 1  # ... and this one is far off it: never stored
                continue
            self.estimation.add_velocity(sample)
            self.velocity_pub.put(sample.encode())
        self._pending.extend(self.frames.poll())
        now_ns = self.clock_ns()
        while self._pending and self._velocity_ready(self._pending[0], now_ns):
            self.process(self._pending.popleft())

    def flush(self) -> None:
        """Process every frame still waiting for its velocity sample (the end of a run)."""
        while self._pending:
            self.process(self._pending.popleft())

    def _velocity_ready(self, record: FrameRecord, now_ns: int) -> bool:
        """A frame is processed once a velocity sample at or after its exposure time is in, so that u(t) is
        interpolated up to the frame rather than held, or once it has waited ``observer.velocity_wait_s`` (the
        stale check then decides). In real time the sample usually arrives before the frame; in lockstep, where
        frames have no transport delay, it comes the serial latency later."""
        newest = self.estimation.velocity.newest_ns
        if newest is not None and newest >= record.header.sample_time_ns:
            return True
        return now_ns - record.receive_ns >= self._wait_ns or len(self._pending) > MAX_PENDING_FRAMES

    def process(self, record: FrameRecord) -> Estimate:
        c = self.counters
        c.frames += 1
        t_frame = record.header.sample_time_ns
        start = time.perf_counter_ns()
        result = self.tracker.update(record.image, t_frame)
        tracked_ns = self.clock_ns()
        c.track_us.append((time.perf_counter_ns() - start) / 1e3)
        if result.ok:
            c.tracked += 1
        else:
            c.lost += 1
        if (line := self.notices.note(record.header.seq, t_frame, result)) is not None:
            self._log(line)
        status, flags = self.estimation.estimate(t_frame, result.normalised if result.ok else None)
        est = self.estimator
        estimate = Estimate(record.header.seq, t_frame, est.x_hat, est.position, result.pixel, status, flags,
                            c.velocities, record.receive_ns, tracked_ns, self.clock_ns())
        self.estimate_pub.put(estimate.encode())
        c.estimates += 1
        self.results.append((t_frame, result.pixel, est.x_hat, est.position, int(result.quality), status))
        return estimate


#: how often a running workstation reports its health and books (the launcher's hang watch)
HEALTH_PERIOD_NS = 100_000_000
#: how often it hands the allocator's free pages back (``rt.periodic.release_free_memory``)
TRIM_PERIOD_NS = 1_000_000_000

InputWrapper = Callable[[object, object, ExperimentConfig], tuple[object, object]]


def run(cfg: ExperimentConfig, bus, serial_url: str, wrap_inputs: InputWrapper | None = None,
        control_key_file: str | None = None) -> int:
    """The workstation process of a real-time run: opens its end of the serial link, reports READY on
    ``rtp/workstation/health``, starts on the launcher's command and processes frames until the run ends or a
    stop command, SIGTERM or SIGINT arrives, or the launcher that started it dies. From the start on its health
    (``ticks``: passes of its loop) and its books (``rtp/workstation/status``) go out at 10 Hz from a thread of
    their own (``HealthReporter``), so a long frame never silences it; the books also go out as one JSON line
    on stderr at the end.
    ``wrap_inputs(frames, velocities, cfg)`` may wrap the inputs (fault injection). Commands not signed with
    the run's control key (``control_key_file``, default the launcher's from the environment) are counted
    (``control_refused``) and ignored. Returns the exit status."""
    stop = {"flag": False}
    for sig in (signal.SIGTERM, signal.SIGINT):  # Ctrl-C to the run's process group, or the launcher's end
        signal.signal(sig, lambda *_: stop.__setitem__("flag", True))
    end_with_launcher()
    if cfg.realtime.opencv_threads:
        cv2.setNumThreads(cfg.realtime.opencv_threads)  # the tracker's pyramids: OpenCV's idle workers spin
    reader = SerialReader(serial_url, baudrate=cfg.link.baudrate,
                          max_abs=(cfg.link.max_speed_mps, cfg.link.max_rate_radps)).start()
    try:
        source = frame_input(cfg, bus)  # FrameSourceError (a UserError) for a source that is refused
        frames, velocities = source, ReaderVelocities(reader)
        if wrap_inputs is not None:
            frames, velocities = wrap_inputs(frames, velocities, cfg)
        ws = Workstation(cfg, make_estimator(cfg), bus, frames, velocities)
        health = bus.publisher(keys.health("workstation"))
        books = bus.publisher(keys.WORKSTATION_STATUS)
        control = ControlChannel(bus.subscribe_fifo(CONTROL_KEY, 64), control_key(control_key_file))
        freeze_heap()  # set-up is done: no full collection of its heap while frames come in
        t0 = wait_for_start(health, control, lambda: stop["flag"])
        if t0 is None:
            return 0
        for started in (frames, velocities) if source is frames else (frames, velocities, source):
            if hasattr(started, "start"):  # the frame input itself too when a fault injector wraps it
                started.start(t0)
        loop = LoopStats()  # only its tick count: the launcher's sign that the loop goes on
        reporter = HealthReporter(health, control, loop, state=ProcessState.RUNNING, period_ns=HEALTH_PERIOD_NS,
                                  on_publish=lambda seq, now: books.put(ws.counters.status(seq, now).encode()))
        reporter.start()
        try:
            end = t0 + ws.end_time_ns
            next_trim = time.monotonic_ns() + TRIM_PERIOD_NS
            while not (stop["flag"] or reporter.stop_requested) and time.monotonic_ns() < end:
                ws.step(time.monotonic_ns() - t0)
                loop.ticks += 1
                if time.monotonic_ns() >= next_trim:  # RSS = what is in use, not a burst's high-water mark
                    release_free_memory()
                    next_trim += TRIM_PERIOD_NS
                if hasattr(ws.frames, "wait"):
                    ws.frames.wait(0.002)  # wakes as soon as a frame arrives; velocities wait at most 2 ms
                else:
                    time.sleep(0.002)  # frames come at 30 Hz; 2 ms of polling latency costs little CPU
            reporter.state = ProcessState.STOPPING  # the loop has ended; what is pending is processed now
            ws.step(time.monotonic_ns() - t0)
            ws.flush()
        finally:
            reporter.close(ProcessState.STOPPING)  # the last health and books, after the last frame
        time.sleep(0.1)
        books = _final_books(ws, reader, frames, velocities, source)
        books["counters"]["control_refused"] = control.refused
        print(json.dumps({"workstation": books}), file=sys.stderr)
        return 0
    finally:
        reader.stop()


def _final_books(ws: Workstation, reader: SerialReader, frames, velocities, source=None) -> dict:
    c = ws.counters
    return {"frames": c.frames, "tracked": c.tracked, "velocities": c.velocities,
            "crc_errors": reader.decoder.crc_errors, "sequence_gaps": reader.decoder.sequence_gaps,
            "serial_us": list(c.serial_us), "track_us": list(c.track_us), "observer_us": list(c.observer_us),
            "counters": c.books() | {"decoder": reader.decoder.counters(),
                                     "frame_source": getattr(source, "counters", {}),  # read, dropped, exhausted
                                     "injected": {**getattr(frames, "injected", {}),
                                                  **getattr(velocities, "injected", {})}}}


def main(argv: Sequence[str] | None = None, wrap_inputs: InputWrapper | None = None) -> int:
    """``python -m rt_pipeline.nodes.workstation --config RESOLVED.json --connect EP --serial URL``: joins the
    bus at EP and runs ``run``."""
    parser = argparse.ArgumentParser(prog=f"python -m {MODULE}")
    parser.add_argument("--config", required=True, help="the resolved config (JSON, from the launcher)")
    parser.add_argument("--connect", required=True, action="append", help="zenoh endpoint of the run's hub")
    parser.add_argument("--serial", required=True, help="pyserial URL of the workstation's end of the link")
    parser.add_argument("--control-key", default=None, metavar="FILE",
                        help="the run's control key (RUN_DIR/control.key; default: the launcher's)")
    parser.add_argument("--zenoh-config", default=None, metavar="FILE", help="a zenoh config file to join the bus "
                        "with: in a secured run (bus.security) RUN_DIR/security/workstation.json5")
    args = parser.parse_args(argv)
    cfg = config_from_dict(json.loads(Path(args.config).read_text()), args.config)
    try:
        bus = Bus(BusConfig(connect=tuple(args.connect), zenoh_config_file=args.zenoh_config))
    except Exception as exc:  # zenoh.ZError (a wrong password, no router) or ConfigError: one line, status 2
        print(f"{MODULE}: error: {open_error(tuple(args.connect), exc)}", file=sys.stderr, flush=True)
        return 2
    try:
        return run(cfg, bus, args.serial, wrap_inputs, args.control_key)
    except UserError as exc:  # e.g. a frame source refused at open: one line (the launcher shows it), status 2
        print(f"{MODULE}: error: {exc}", file=sys.stderr, flush=True)
        return 2
    finally:
        bus.close()


if __name__ == "__main__":
    raise SystemExit(main())
