"""The workstation's inputs: camera frames and velocity samples, each an object with ``poll() -> list``.

Frames come as ``FrameRecord`` (header, grey image, arrival time on the workstation's clock) from the bus
(``rtp/camera/frame``: a ``FrameHeader`` followed by the raw pixels), from a zenoh subscription that wakes the
workstation as a frame arrives, or from any ``rt_pipeline.io.frames`` source (``SourceFrames``: a real camera,
a stream, a video file, a folder). Velocities come as (``CameraVelocity``, arrival ns) from the serial link,
decoded like a real port's bytes.

A source by URL (``frame_input``, ``open_camera_source``) is checked when it is opened, before the run: a frame
size other than ``camera.width_px`` x ``camera.height_px`` is refused with one line (``FrameSourceError``) unless
``camera.source_resize`` (then resized, with a warning once), and footage paced by "timestamps" needs a time stamp
on every frame. Nothing is read before ``start(t0_ns)``; from then on footage is paced by ``FramePacing``
(``camera.source_pacing``) and stamped on the run's clock, live sources come at their own rate, stamped when
read; every frame not handed over is counted (``SourceFrames``).

An input may also have ``wait(timeout_s) -> bool`` (block until something is there), ``start(t0_ns)`` (called
with the monotonic clock at the experiment's t = 0 when a real-time run starts) and ``injected`` (a count of what
a fault injector did to it).
"""

from __future__ import annotations

import atexit
import collections
import queue
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from rt_pipeline.errors import FrameSourceError, WireError
from rt_pipeline.experiment.config import ExperimentConfig
from rt_pipeline.io.frames import FramePacing, FrameSource, open_frame_source
from rt_pipeline.io.frames import FrameRecord as FrameIn
from rt_pipeline.rt.clock import Clock, RealClock
from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import DEFAULT_SAMPLE_WINDOW_S, FrameHeader, decode_frame
from rt_pipeline.wire.velocity_frame import Decoder


@dataclass
class FrameRecord:
    header: FrameHeader
    image: np.ndarray
    receive_ns: int


def frame_record(data: bytes, receive_ns: int) -> FrameRecord | None:
    """A frame message (header + pixels) as a record, or None when it is not a well-formed frame."""
    try:
        header = decode_frame(data)
    except WireError:
        return None
    pixels = np.frombuffer(data, np.uint8, offset=FrameHeader.SIZE).reshape(header.height, header.stride)
    return FrameRecord(header, pixels[:, : header.width], receive_ns)


class BusFrames:
    """Frames from a bus subscription (``rtp/camera/frame``), stamped with ``clock_ns`` when polled."""

    def __init__(self, bus, key: str = keys.CAMERA_FRAME, capacity: int = 64,
                 clock_ns=time.monotonic_ns) -> None:
        self.sub = bus.subscribe_fifo(key, capacity)
        self.clock_ns = clock_ns
        self.bad = 0

    def poll(self) -> list[FrameRecord]:
        out = []
        while (sample := self.sub.try_recv()) is not None:
            record = frame_record(sample.payload.to_bytes(), self.clock_ns())
            if record is None:
                self.bad += 1
            else:
                out.append(record)
        return out


class ArrivingFrames:
    """Frames from a zenoh subscription whose callback stamps each arrival and hands it to a queue (no other
    work in zenoh's thread); ``wait(timeout_s)`` blocks until a frame is there, so the workstation reacts to a
    frame at once instead of at its next poll."""

    def __init__(self, bus, key: str = keys.CAMERA_FRAME, capacity: int = 8,
                 window_s: float = DEFAULT_SAMPLE_WINDOW_S) -> None:
        self._queue: queue.Queue = queue.Queue(maxsize=capacity)
        self._pending: list = []
        self.window_ns = round(window_s * 1e9)
        self.bad = 0
        self.dropped = 0  # frames that found the queue full (the workstation fell behind)
        self.off_clock = 0  # frames stamped further than window_s from their arrival: dropped, never used

        def on_sample(sample) -> None:
            try:
                self._queue.put_nowait((time.monotonic_ns(), sample.payload.to_bytes()))
            except queue.Full:
                self.dropped += 1

        self.sub = bus.session.declare_subscriber(key, on_sample)

    def wait(self, timeout_s: float) -> bool:
        if self._pending:
            return True
        try:
            self._pending.append(self._queue.get(timeout=timeout_s))
        except queue.Empty:
            return False
        return True

    def poll(self) -> list[FrameRecord]:
        items, self._pending = self._pending, []
        while True:
            try:
                items.append(self._queue.get_nowait())
            except queue.Empty:
                break
        out = []
        for arrival, data in items:
            record = frame_record(data, arrival)
            if record is None:
                self.bad += 1
            elif abs(record.header.sample_time_ns - arrival) > self.window_ns:
                self.off_clock += 1
            else:
                out.append(record)
        return out

    @property
    def counters(self) -> dict[str, int]:
        return {"bad": self.bad, "dropped": self.dropped, "off_clock": self.off_clock}


class FrameFit:
    """Frames of the configured size, ``camera.width_px`` x ``camera.height_px``, from a source: one of another
    size is refused (``FrameSourceError``: one line naming the source's URL, both sizes and the config keys) or,
    with ``resize`` (``camera.source_resize``), resized by cv2.resize (INTER_AREA when it shrinks, else
    INTER_LINEAR) with a one-line warning on stderr, once. ``check(size)`` judges a size known at open;
    calling the object fits a frame (``resized`` counts the frames resized)."""

    def __init__(self, url: str, width: int, height: int, resize: bool = False,
                 warn: Callable[[str], None] | None = None) -> None:
        self.url = url
        self.size = (int(width), int(height))
        self.resize = bool(resize)
        self._warn = _warn if warn is None else warn
        self.warned = False
        self.resized = 0

    def check(self, size: tuple[int, int] | None) -> None:
        """Refuse (FrameSourceError) or accept with a warning a source of frame size ``size`` = (width, height)
        px; None (not known before a frame) passes."""
        if size is None or tuple(size) == self.size:
            return
        (w, h), (W, H) = size, self.size
        if not self.resize:
            raise FrameSourceError(f"{self.url}: its frames are {w}x{h} px but camera.width_px x camera.height_px "
                                   f"is {W}x{H}: set those keys (and camera.K_c) to the source's, or "
                                   f"camera.source_resize = true to resize its frames")
        if not self.warned:
            self.warned = True
            self._warn(f"warning: {self.url}: its frames are {w}x{h} px, resized to camera.width_px x "
                       f"camera.height_px = {W}x{H} (camera.source_resize = true); camera.K_c must be the "
                       f"calibration of the resized image")

    def __call__(self, image: np.ndarray) -> np.ndarray:
        h, w = image.shape[:2]
        if (w, h) == self.size:
            return image
        self.check((w, h))
        W, H = self.size
        self.resized += 1
        shrink = w >= W and h >= H
        return cv2.resize(image, (W, H), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def _warn(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def open_camera_source(cfg: ExperimentConfig, url: str | None = None,
                       **options: Any) -> tuple[FrameSource, FrameFit, FramePacing | None]:
    """The frame source of ``url`` (default ``camera.source_url``), opened and checked before any frame is taken:
    its size when it is known at open (``FrameFit``), and for footage paced by "timestamps" a time stamp of its
    own on every frame. Returns the source, its ``FrameFit`` and, for footage, its ``FramePacing``
    (``camera.source_pacing`` at ``camera.frame_rate_hz``; None for a live source, which is not paced).
    ``FrameSourceError`` naming the URL when it cannot be opened or is refused (the source is closed then)."""
    cam = cfg.camera
    url = cam.source_url if url is None else url
    source = open_frame_source(url, **options)
    try:
        fit = FrameFit(url, cam.width_px, cam.height_px, cam.source_resize)
        fit.check(source.size)
        pacing = None
        if not source.live:
            if cam.source_pacing == "timestamps" and not source.stamped:
                raise FrameSourceError(f'{url}: camera.source_pacing = "timestamps" needs a time stamp for every '
                                       f'frame: {source.unstamped_reason()} (camera.source_pacing = "rate" paces '
                                       f"at camera.frame_rate_hz)")
            pacing = FramePacing(cam.source_pacing, cam.frame_rate_hz)
    except BaseException:
        source.close()
        raise
    return source, fit, pacing


#: frames read but not yet polled beyond this: the oldest is dropped (and counted)
SOURCE_CAPACITY = 8
#: the reader's longest single sleep, so that ``close`` is never held up by a frame due far ahead
_MAX_SLEEP_NS = 50_000_000
#: a first frame of footage released this long after the start is reported (its stamps may have another origin)
_FAR_FIRST_FRAME_NS = 5_000_000_000


class SourceFrames:
    """Frames from an ``rt_pipeline.io.frames`` source (a camera, a video, a folder, a stream by URL), read by a
    thread of its own so that a blocking grab never holds up the workstation; ``poll()`` hands over what has
    arrived, ``wait(timeout_s)`` blocks until a frame is there.

    Nothing is read before ``start(t0_ns)`` (the CLOCK_MONOTONIC of the experiment's t = 0; a second call is
    ignored). Footage is paced by ``pacing`` (``FramePacing``): frame k is read ahead, held until t0_ns +
    offset, then handed over, stamped with ``sample_time_ns`` = t0_ns + offset (its exposure mid-time on the
    run's clock) and ``receive_ns`` = the clock when it was handed over. A live source (``pacing`` None) is read
    as its frames come, each stamped with the source's own exposure time on this machine's clock when it has one
    (a zenoh frame), else with its read time, ``receive_ns`` its read time. Every frame goes through ``fit``.

    Nothing is lost silently: ``dropped`` counts every frame not handed over, ``late`` (the reader is behind:
    footage whose release time is more than ``MAX_LATE_PERIODS`` frame periods past when the reader comes to it
    is skipped without being decoded, as the emulated camera drops the frames it is too late to render; the
    frame it then decodes is handed over, so a reader slower than the footage still delivers its newest frames),
    ``overflow`` (more than ``capacity`` frames waiting: the consumer is behind; the oldest goes) and
    ``out_of_order`` (a time stamp not after the previous one). ``exhausted`` is True once footage has ended
    (reported by a line on stderr). The reader stops at ``close()`` or at the interpreter's exit.
    A ``FrameSourceError`` in the reader (a frame of the wrong size) is raised by the next ``poll()`` once the
    frames before it have been handed over. ``counters`` holds the books.
    """

    def __init__(self, source: FrameSource, fit: FrameFit | None = None, pacing: FramePacing | None = None,
                 capacity: int = SOURCE_CAPACITY, clock: Clock | None = None,
                 warn: Callable[[str], None] | None = None) -> None:
        if pacing is None and not source.live:
            raise ValueError(f"{source.url}: footage needs a FramePacing (its stamps are not on the run's clock)")
        self.source = source
        self.fit = fit
        self.pacing = pacing
        self.capacity = int(capacity)
        self.clock: Clock = RealClock() if clock is None else clock
        self._warn = _warn if warn is None else warn
        self.t0_ns: int | None = None
        self.delivered = 0
        self.late = 0
        self.overflow = 0
        self.exhausted = False
        self._items: collections.deque[FrameRecord] = collections.deque()
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._handover = threading.Lock()  # who closes the source: close(), or a reader still inside a read
        self._reader_done = False
        self._reader_closes = False
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._first = True

    @property
    def dropped(self) -> int:
        """Frames read and not handed over (late, overflow, out of order)."""
        return self.late + self.overflow + self.out_of_order

    @property
    def out_of_order(self) -> int:
        return self.pacing.out_of_order if self.pacing is not None else 0

    @property
    def counters(self) -> dict[str, int | bool]:
        """The books: handed over, dropped (and why), resized, the source's own counters, exhausted."""
        return {"frames": self.delivered, "dropped": self.dropped, "late": self.late, "overflow": self.overflow,
                "out_of_order": self.out_of_order, "resized": self.fit.resized if self.fit is not None else 0,
                "read": self.source.frames, "read_errors": self.source.errors, "read_gaps": self.source.gaps,
                "exhausted": self.exhausted}

    def start(self, t0_ns: int) -> None:
        """The run starts at ``t0_ns`` (CLOCK_MONOTONIC of t = 0): the reader thread starts now."""
        if self._thread is not None:
            return
        self.t0_ns = int(t0_ns)
        self._thread = threading.Thread(target=self._run, name=f"frames {self.source.url}", daemon=True)
        self._thread.start()
        atexit.register(self.close)  # a reader inside cv2 when the interpreter ends would abort the process

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                if self.pacing is not None:
                    self._skip_late()
                record = self.source.read(timeout_s=0.1)  # None: no frame in 0.1 s, counted as a gap by the source
                if record is None:
                    if self.source.exhausted:
                        self.exhausted = True
                        self._warn(f"{self.source.url}: end of footage after {self.source.frames} frames "
                                   f"({self.dropped} dropped)")
                        break
                    continue
                item = self._live(record) if self.pacing is None else self._paced(record)
                if item is not None:
                    self._put(item)
        except BaseException as exc:  # raised in the consumer's thread by poll()
            self._error = exc
        finally:
            with self._handover:
                self._reader_done = True
                if self._reader_closes:  # close() gave up waiting for this read: the source is ours to close
                    self.source.close()
        with self._cv:
            self._cv.notify_all()

    def _paced(self, record: FrameIn) -> FrameRecord | None:
        assert self.pacing is not None and self.t0_ns is not None
        offset = self.pacing.offset_ns(record.index, record.t_exposure_ns)
        if offset is None:
            return None  # out of order: counted by the pacing
        if self._first and offset > _FAR_FIRST_FRAME_NS:
            self._warn(f"warning: {self.source.url}: its first frame is stamped {offset / 1e9:.3f} s after the "
                       f"footage's start, so it is released that long after the run's start (time stamps are "
                       f"taken as time since the footage's start)")
        self._first = False
        image = record.image if self.fit is None else self.fit(record.image)
        release = self.t0_ns + offset
        if not self._sleep_until(release):
            return None  # closed while it waited
        return _source_record(record.seq, release, image, self.clock.now_ns())

    def _skip_late(self) -> None:
        """Pass over, undecoded, the frames of footage whose release time is too far past (``FramePacing.late``);
        a source that cannot peek decodes them, and they go out late."""
        assert self.pacing is not None and self.t0_ns is not None
        while not self._stop.is_set() and (peeked := self.source.peek()) is not None:
            try:
                offset = self.pacing.time_ns(*peeked)
            except ValueError:
                return  # the read that follows reports it
            if not self.pacing.late(offset, self.clock.now_ns() - self.t0_ns):
                return
            self.source.skip()
            self.late += 1

    def _live(self, record: FrameIn) -> FrameRecord:
        image = record.image if self.fit is None else self.fit(record.image)
        t = record.t_exposure_ns if record.t_exposure_ns is not None else record.t_receive_ns
        return _source_record(record.seq, t, image, record.t_receive_ns)

    def _sleep_until(self, deadline_ns: int) -> bool:
        while (now := self.clock.now_ns()) < deadline_ns:
            if self._stop.is_set():
                return False
            self.clock.sleep_until(min(deadline_ns, now + _MAX_SLEEP_NS))
        return True

    def _put(self, item: FrameRecord) -> None:
        with self._cv:
            if len(self._items) >= self.capacity:
                self._items.popleft()
                self.overflow += 1
            self._items.append(item)
            self._cv.notify_all()

    def wait(self, timeout_s: float) -> bool:
        """Block until a frame (or the reader's error) is there, at most ``timeout_s``; whether one is."""
        with self._cv:
            if not self._items and self._error is None:
                self._cv.wait(timeout_s)
            return bool(self._items) or self._error is not None

    def poll(self) -> list[FrameRecord]:
        with self._cv:
            out = list(self._items)
            self._items.clear()
        if not out and self._error is not None:
            raise self._error
        self.delivered += len(out)
        return out

    def close(self) -> None:
        """Stop the reader and close the source; a read still under way after 1 s (a blocking driver) closes it
        itself when it returns, never the source under its feet."""
        self._stop.set()
        if self._thread is not None:
            atexit.unregister(self.close)
            self._thread.join(timeout=1.0)
            with self._handover:
                if not self._reader_done:
                    self._reader_closes = True
                    return
        self.source.close()


def _source_record(seq: int, sample_time_ns: int, image: np.ndarray, receive_ns: int) -> FrameRecord:
    h, w = image.shape[:2]
    return FrameRecord(FrameHeader(seq, sample_time_ns, w, h, w, FrameHeader.GREY8, 0), image, receive_ns)


def frame_input(cfg: ExperimentConfig, bus: Any) -> BusFrames | ArrivingFrames | SourceFrames:
    """The workstation's frame input from camera.source_url: the bus for zenoh:KEY, else the source opened and
    checked by ``open_camera_source`` (FrameSourceError before the run when it is refused), read from start."""
    url = cfg.camera.source_url
    if url.startswith("zenoh:"):
        key = url.partition(":")[2] or keys.CAMERA_FRAME
        if hasattr(bus, "session"):  # a zenoh session: stamp arrivals in the callback, wake on each frame
            return ArrivingFrames(bus, key=key, capacity=8, window_s=cfg.bus.sample_window_s)
        return BusFrames(bus, key=key, capacity=8)
    return SourceFrames(*open_camera_source(cfg))


class LinkVelocities:
    """Velocity samples from a lockstep serial line (``read_arrived()``), decoded like a real port's bytes."""

    def __init__(self, link, max_abs: tuple[float, float] | None = None) -> None:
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
