"""The workstation's inputs: camera frames and velocity samples, each an object with ``poll() -> list``.

Frames come as ``FrameRecord`` (header, grey image, arrival time on the workstation's clock) from the bus
(``rtp/camera/frame``: a ``FrameHeader`` followed by the raw pixels), from a zenoh subscription that wakes the
workstation as a frame arrives, or from any ``rt_pipeline.io.frames`` source (a real camera, a video, a folder).
Velocities come as (``CameraVelocity``, arrival ns) from the serial link, decoded like a real port's bytes.

An input may also have ``wait(timeout_s) -> bool`` (block until something is there), ``start(t0_ns)`` (called
with the monotonic clock at the experiment's t = 0 when a real-time run starts) and ``injected`` (a count of what
a fault injector did to it).
"""

from __future__ import annotations

import collections
import queue
import threading
import time
from dataclasses import dataclass

import numpy as np

from rt_pipeline.errors import WireError
from rt_pipeline.experiment.config import ExperimentConfig
from rt_pipeline.io.frames import open_frame_source
from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import FrameHeader, decode_frame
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

    def __init__(self, bus, key: str = keys.CAMERA_FRAME, capacity: int = 8) -> None:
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
            else:
                out.append(record)
        return out


class SourceFrames:
    """Frames from any ``rt_pipeline.io.frames`` source (a real camera by URL), read by a thread of its own so
    that a blocking grab never holds up the workstation; ``poll()`` hands over what has arrived."""

    def __init__(self, source, capacity: int = 8) -> None:
        self.source = source
        self._items: collections.deque = collections.deque(maxlen=capacity)
        self._stop = threading.Event()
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
    return SourceFrames(open_frame_source(url))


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
