"""The main workstation (the thesis's Windows laptop): grab, track, convert, integrate the observer, publish.

Per frame (Section 5.1, DESIGN.md sections 5-6): track the marker (``MarkerTracker``: KLT with re-anchoring),
convert the pixel to normalised coordinates with the *configured* Kc (the calibrated one, not the camera's true
intrinsics), take the camera velocity from the serial link's samples interpolated to the frame's exposure
time (``VelocityBuffer``), integrate the UIO from the previous frame to this one, and publish the estimate on
``rtp/observer/estimate``. Received velocities are re-published on ``rtp/workstation/velocity`` so the
recorder logs them as received beside the PUMA's own copy.

The node has no math of its own; it wires sources to ``rt_pipeline.core``. ``step(t_ns)`` polls its sources
(lockstep, or a thread of its own in real time); sources are objects with ``poll() -> list``.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from rt_pipeline.config import ExperimentConfig
from rt_pipeline.core.tracker import MarkerTracker, TrackerConfig
from rt_pipeline.core.uio import ObserverStatus
from rt_pipeline.core.uio_matrices import ObserverMatrices
from rt_pipeline.core.velocity_buffer import VelocityBuffer
from rt_pipeline.experiment import make_observer
from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import CameraVelocity, Estimate, FrameHeader, WireError, decode

#: per-frame samples kept for statistics (30 Hz: 55 minutes)
STAT_SAMPLES = 100_000
#: frames waiting for their velocity sample beyond this are processed anyway (a clock that does not advance)
MAX_PENDING_FRAMES = 32


@dataclass
class FrameRecord:
    header: FrameHeader
    image: np.ndarray
    receive_ns: int


class BusFrames:
    """Frames from a bus subscription (``rtp/camera/frame``): header + raw grey pixels."""

    def __init__(self, bus, key: str = keys.CAMERA_FRAME, capacity: int = 64,
                 clock_ns=time.monotonic_ns) -> None:
        self.sub = bus.subscribe_fifo(key, capacity)
        self.clock_ns = clock_ns
        self.bad = 0

    def poll(self) -> list[FrameRecord]:
        out = []
        while (sample := self.sub.try_recv()) is not None:
            data = sample.payload.to_bytes()
            try:
                header = decode(data)
            except WireError:
                self.bad += 1
                continue
            if not isinstance(header, FrameHeader) or len(data) - FrameHeader.SIZE != header.stride * header.height:
                self.bad += 1
                continue
            pixels = np.frombuffer(data, np.uint8, offset=FrameHeader.SIZE).reshape(header.height, header.stride)
            out.append(FrameRecord(header, pixels[:, : header.width], self.clock_ns()))
        return out


class ArrivingFrames:
    """Frames from a zenoh subscription whose callback stamps each arrival and hands it to a queue (no other
    work in zenoh's thread); ``wait(timeout_s)`` blocks until a frame is there, so the workstation reacts to a
    frame at once instead of at its next poll."""

    def __init__(self, bus, key: str = keys.CAMERA_FRAME, capacity: int = 8) -> None:
        import queue

        self._queue: queue.Queue = queue.Queue(maxsize=capacity)
        self._pending: list = []
        self.bad = 0
        self.dropped = 0  # frames that found the queue full (the workstation fell behind)

        def on_sample(sample) -> None:
            try:
                self._queue.put_nowait((time.monotonic_ns(), sample.payload.to_bytes()))
            except queue.Full:
                self.dropped += 1

        self.sub = bus.session.declare_subscriber(key, on_sample)

    def wait(self, timeout_s: float) -> bool:
        import queue

        if self._pending:
            return True
        try:
            self._pending.append(self._queue.get(timeout=timeout_s))
        except queue.Empty:
            return False
        return True

    def poll(self) -> list[FrameRecord]:
        import queue

        items, self._pending = self._pending, []
        while True:
            try:
                items.append(self._queue.get_nowait())
            except queue.Empty:
                break
        out = []
        for arrival, data in items:
            record = _frame_record(data, arrival)
            if record is None:
                self.bad += 1
            else:
                out.append(record)
        return out


def _frame_record(data: bytes, receive_ns: int) -> FrameRecord | None:
    try:
        header = decode(data)
    except WireError:
        return None
    if not isinstance(header, FrameHeader) or len(data) - FrameHeader.SIZE != header.stride * header.height:
        return None
    pixels = np.frombuffer(data, np.uint8, offset=FrameHeader.SIZE).reshape(header.height, header.stride)
    return FrameRecord(header, pixels[:, : header.width], receive_ns)


class SourceFrames:
    """Frames from any ``rt_pipeline.io.frames`` source (a real camera by URL), read by a thread of its own so
    that a blocking grab never holds up the workstation; ``poll()`` hands over what has arrived."""

    def __init__(self, source, capacity: int = 8) -> None:
        import collections
        import threading

        self.source = source
        self._items: collections.deque = collections.deque(maxlen=capacity)
        self._stop = threading.Event()
        self._seq = 0
        self._thread = threading.Thread(target=self._run, name=f"frames {source.url}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            record = self.source.read(timeout_s=0.1)  # None: no frame in 0.1 s, counted as a gap by the source
            if record is None:
                continue
            image = record.image
            h, w = image.shape[:2]
            t = record.t_exposure_ns if record.t_exposure_ns is not None else record.t_receive_ns
            header = FrameHeader(record.seq, t, w, h, w, FrameHeader.GREY8, 0)
            self._items.append(FrameRecord(header, image, record.t_receive_ns))

    def poll(self) -> list[FrameRecord]:
        out = []
        while self._items:
            out.append(self._items.popleft())
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.source.close()


def frame_input(cfg: ExperimentConfig, bus):
    """The workstation's frame input from camera.source_url: the bus for zenoh:KEY, else an opened source."""
    url = cfg.camera.source_url
    if url.startswith("zenoh:"):
        key = url.partition(":")[2] or keys.CAMERA_FRAME
        if hasattr(bus, "session"):  # a zenoh session: stamp arrivals in the callback, wake on each frame
            return ArrivingFrames(bus, key=key, capacity=8)
        return BusFrames(bus, key=key, capacity=8)
    from rt_pipeline.io.frames import open_frame_source

    return SourceFrames(open_frame_source(url))


@dataclass
class WorkstationCounters:
    frames: int = 0
    tracked: int = 0
    lost: int = 0
    estimates: int = 0
    velocities: int = 0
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


def tracker_config(cfg: ExperimentConfig) -> TrackerConfig:
    t = cfg.tracker
    return TrackerConfig(width_px=cfg.camera.width_px, height_px=cfg.camera.height_px,
                         nominal_depth_m=cfg.scene.camera_height_m, refinement=t.refinement, window_px=t.window_px,
                         pyramid_levels=t.pyramid_levels, fb_threshold_px=t.fb_threshold_px)


class Workstation:
    """Build once with the config, the observer's matrices and two sources; ``step`` polls and processes."""

    name = "workstation"

    def __init__(self, cfg: ExperimentConfig, matrices: ObserverMatrices, bus, frames, velocities,
                 period_ns: int = 1_000_000, clock_ns=time.monotonic_ns) -> None:
        self.cfg = cfg
        self.period_ns = period_ns
        self.start_time_ns = 0
        self.end_time_ns = round((cfg.experiment.duration_s + 2.0) * 1e9)  # past the robots, to drain the link
        cam = cfg.camera
        self.tracker = MarkerTracker(tracker_config(cfg), np.array(cam.K_c))
        self.estimator = cfg.observer.estimator
        if self.estimator == "uio":
            self.observer = make_observer(cfg, matrices)
        else:  # one config key away: observer.estimator
            from rt_pipeline.estimators import EstimatorUnavailableError, make_estimator

            try:
                self.observer = make_estimator(cfg, self.estimator)
            except EstimatorUnavailableError as exc:  # e.g. no design within the noise budget: say so, go on
                print(f"workstation: {exc}; using the UIO with the {cfg.observer.gains} gains", file=sys.stderr)
                self.estimator = "uio"
                self.observer = make_observer(cfg, matrices)
        self.velocity = VelocityBuffer()
        self._pending: deque[FrameRecord] = deque()
        self._wait_ns = round(cfg.observer.velocity_wait_s * 1e9)
        self.frames = frames
        self.velocities = velocities
        self.clock_ns = clock_ns
        self.estimate_pub = bus.publisher(keys.ESTIMATE)
        self.velocity_pub = bus.publisher(keys.key("workstation", "velocity"))
        self.t_first_ns: int | None = None
        self._last_update_ns = 0
        self._restart = False
        self._stale = False
        self.counters = WorkstationCounters()
        # (t, pixel, x_hat, position, quality, status) of the newest frames (all of a run of an hour or less)
        self.results: deque[tuple[int, tuple, tuple, tuple, int, int]] = deque(maxlen=STAT_SAMPLES)

    def step(self, t_ns: int) -> None:
        for sample, received in self.velocities.poll():
            self.counters.serial_us.append((received - sample.sample_time_ns) / 1e3)
            self.velocity.add(sample.sample_time_ns, (*sample.v_c, *sample.omega))
            self.velocity_pub.put(CameraVelocity(sample.seq, sample.sample_time_ns, sample.v_c,
                                                 sample.omega).encode())
            self.counters.velocities += 1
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
        interpolated up to the frame rather than held (DESIGN.md section 6), or once it has waited
        ``observer.velocity_wait_s`` (the stale check then decides). In real time the sample usually arrives
        before the frame; in lockstep, where frames have no transport delay, it comes the serial latency later."""
        newest = self.velocity.newest_ns
        if newest is not None and newest >= record.header.sample_time_ns:
            return True
        return now_ns - record.receive_ns >= self._wait_ns or len(self._pending) > MAX_PENDING_FRAMES

    def _velocity_stale(self, t_frame_ns: int) -> bool:
        """No velocity sample within ``observer.velocity_stale_s`` of the frame; counts episodes and recoveries."""
        age = self.velocity.age_ns(t_frame_ns)
        stale = age is None or age > self.cfg.observer.velocity_stale_s * 1e9
        if stale and not self._stale and self.counters.velocities:
            self.counters.stale_episodes += 1
        elif not stale and self._stale:
            self.counters.recoveries += 1
        self._stale = stale
        return stale

    def process(self, record: FrameRecord) -> Estimate:
        c = self.counters
        c.frames += 1
        t_frame = record.header.sample_time_ns
        start = time.perf_counter_ns()
        result = self.tracker.update(record.image, t_frame)
        tracked_ns = self.clock_ns()
        c.track_us.append((time.perf_counter_ns() - start) / 1e3)
        flags = 0
        opts = self.cfg.observer
        stale = self._velocity_stale(t_frame)
        if stale:
            flags |= Estimate.FLAG_VELOCITY_STALE
            c.stale_frames += 1
        obs = self.observer
        status = int(ObserverStatus.NOT_INITIALISED)
        if not result.ok:
            c.lost += 1
            flags |= Estimate.FLAG_NO_MEASUREMENT
            status = int(ObserverStatus.NOT_INITIALISED) if self.t_first_ns is None else 0
        else:
            c.tracked += 1
            y = result.normalised
            start = time.perf_counter_ns()
            t_rel = (t_frame - (self.t_first_ns or t_frame)) / 1e9
            if self.t_first_ns is None:
                self.t_first_ns = t_frame
                obs.reset(0.0, y, 1.0 / opts.initial_depth_m)
                status = int(ObserverStatus.OK)
            elif stale and opts.on_stale_velocity == "hold":
                self._restart = True  # the estimate is held; integration resumes from it when velocities return
                c.held_frames += 1
                status = int(ObserverStatus.OK)
            elif self._restart or t_frame - self._last_update_ns > opts.max_measurement_gap_s * 1e9:
                # after a hold, or a gap too long to interpolate y across: restart from the held depth
                obs.reset(t_rel, y, obs.x_hat[2])
                self._restart = False
                c.restarts += 1
                status = int(ObserverStatus.OK)
            else:
                status = int(obs.update(t_rel, y, self.velocity.callable_s(self.t_first_ns)))
                if status < 0:
                    c.observer_errors += 1
                if status == ObserverStatus.DEPTH_CLAMPED:
                    flags |= Estimate.FLAG_DEPTH_CLAMPED
            if not (stale and opts.on_stale_velocity == "hold"):
                self._last_update_ns = t_frame
            c.observer_us.append((time.perf_counter_ns() - start) / 1e3)
        estimate = Estimate(record.header.seq, t_frame, obs.x_hat, obs.position, result.pixel, status, flags,
                            self.counters.velocities, record.receive_ns, tracked_ns, self.clock_ns())
        self.estimate_pub.put(estimate.encode())
        c.estimates += 1
        self.results.append((t_frame, result.pixel, obs.x_hat, obs.position, int(result.quality), status))
        return estimate


class LinkVelocities:
    """Velocity samples from a lockstep serial line (``read_arrived()``), decoded like a real port's bytes."""

    def __init__(self, link, max_abs: tuple[float, float] | None = None) -> None:
        from rt_pipeline.wire.velocity_frame import Decoder

        self.link = link
        self.decoder = Decoder() if max_abs is None else Decoder(max_abs=max_abs[0], max_abs_omega=max_abs[1])

    def poll(self) -> list:
        out = []
        for arrival, chunk in self.link.read_arrived():
            out += [(sample, arrival) for sample in self.decoder.feed(chunk)]
        return out


class ReaderVelocities:
    """Velocity samples from a ``SerialReader`` thread's channel (real time)."""

    def __init__(self, reader) -> None:
        self.reader = reader
        self.decoder = reader.decoder

    def poll(self) -> list:
        return self.reader.channel.drain()


def main(argv: list[str] | None = None) -> int:
    """``python -m rt_pipeline.nodes.workstation --config RESOLVED.json --connect EP --serial URL [--gains G]``

    The workstation process of a real-time run: joins the bus, opens its end of the serial link, reports READY
    on ``rtp/workstation/health``, starts on the launcher's command and processes frames until the run ends.
    """
    import argparse
    import json
    import signal
    import sys
    from pathlib import Path

    from rt_pipeline.config import config_from_dict
    from rt_pipeline.experiment import make_gains
    from rt_pipeline.io.bus import Bus, BusConfig
    from rt_pipeline.io.serial_link import SerialReader
    from rt_pipeline.rt.handshake import stop_requested, wait_for_start
    from rt_pipeline.rt.periodic import freeze_heap
    from rt_pipeline.wire.messages import Health

    parser = argparse.ArgumentParser(prog="python -m rt_pipeline.nodes.workstation")
    parser.add_argument("--config", required=True)
    parser.add_argument("--connect", required=True, action="append")
    parser.add_argument("--serial", required=True)
    parser.add_argument("--gains", choices=("design", "thesis"), default=None)
    args = parser.parse_args(argv)
    cfg = config_from_dict(json.loads(Path(args.config).read_text()), args.config)
    matrices = make_gains(cfg, gains=args.gains, find_max_beta=False).matrices
    stop = {"flag": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__("flag", True))
    bus = Bus(BusConfig(connect=tuple(args.connect)))
    reader = SerialReader(args.serial, baudrate=cfg.link.baudrate,
                          max_abs=(cfg.link.max_speed_mps, cfg.link.max_rate_radps)).start()
    try:
        frames, velocities = frame_input(cfg, bus), ReaderVelocities(reader)
        from rt_pipeline.nodes.fault_injection import FaultyFrames, FaultyVelocities, plan_from_config

        plan = plan_from_config(cfg)
        if plan:  # a fault schedule (rtp soak): its epoch is the run's t0, set at the start
            frames, velocities = FaultyFrames(frames, plan, 0), FaultyVelocities(velocities, plan, 0)
        ws = Workstation(cfg, matrices, bus, frames, velocities)
        health = bus.publisher(keys.health("workstation"))
        control = bus.subscribe_fifo("rtp/launcher/control", 64)
        freeze_heap()  # set-up is done: no full collection of its heap while frames come in (34 ms)
        t0 = wait_for_start(health, control, lambda: stop["flag"])
        seq = 1
        if t0 is None:
            return 0
        if plan:
            frames.epoch_ns = velocities.epoch_ns = t0
        end = t0 + ws.end_time_ns
        next_health = time.monotonic_ns()
        while not stop["flag"] and time.monotonic_ns() < end:
            now = time.monotonic_ns()
            ws.step(now - t0)
            if now >= next_health:
                c = ws.counters
                health.put(Health(seq, now, 2, c.frames, c.lost, c.observer_errors, 0, 0, 0, 0, 0, 0).encode())
                seq += 1
                next_health = now + 100_000_000  # 10 Hz: the launcher's hang watch
                if stop_requested(control):
                    break
            if hasattr(ws.frames, "wait"):
                ws.frames.wait(0.002)  # wakes as soon as a frame arrives; velocities wait at most 2 ms
            else:
                time.sleep(0.002)  # frames come at 30 Hz; 2 ms of polling latency costs little CPU
        ws.step(time.monotonic_ns() - t0)
        ws.flush()
        health.put(Health(seq, time.monotonic_ns(), 3, ws.counters.frames, ws.counters.lost, 0, 0, 0, 0, 0, 0, 0
                          ).encode())
        time.sleep(0.1)
        print(json.dumps({"workstation": {"frames": ws.counters.frames, "tracked": ws.counters.tracked,
                                          "velocities": ws.counters.velocities,
                                          "crc_errors": reader.decoder.crc_errors,
                                          "sequence_gaps": reader.decoder.sequence_gaps,
                                          "serial_us": list(ws.counters.serial_us),
                                          "track_us": list(ws.counters.track_us),
                                          "observer_us": list(ws.counters.observer_us),
                                          "counters": ws.counters.books() | {
                                              "decoder": reader.decoder.counters(),
                                              "injected": {**getattr(frames, "injected", {}),
                                                           **getattr(velocities, "injected", {})}}}}),
              file=sys.stderr)
        return 0
    finally:
        reader.stop()
        bus.close()


if __name__ == "__main__":
    raise SystemExit(main())
