"""The live view of a running experiment: a Foxglove WebSocket server (the ``foxglove-sdk`` package) fed from the
run's streams, for Foxglove's "Open connection" (``rtp run --live``; docs/WIRE.md, "Live view").

Channels (Foxglove's own schemas, protobuf-encoded by the SDK):

- ``/tf`` (``foxglove.FrameTransform``): ``world`` -> ``camera`` and ``world`` -> ``target`` from the robots'
  ``state`` streams, at most 30 a second each (thinned in ``offer``);
- ``/estimate`` (``foxglove.PoseInFrame``): the workstation's estimate of the target in the ``camera`` frame, every
  frame with a finite estimate;
- ``/camera/image`` (``foxglove.RawImage``, ``mono8``): every camera frame.

Time stamps are the messages' ``sample_time_ns`` (the run's time base). The launcher hands payloads over with
``offer`` from its recording thread; they wait in a bounded queue (``QUEUE_SIZE``; a payload that finds it full
is dropped and counted in ``dropped``) for the view's own thread, so a slow viewer never holds the recording.
"""

from __future__ import annotations

import math
import queue
import threading
import time

from rt_pipeline.errors import UserError, WireError
from rt_pipeline.io.foxglove import CAMERA, ESTIMATE_SOURCE, FRAME_SOURCES, WORLD
from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import (
    Estimate,
    FrameHeader,
    decode,
    robot_state_values,
    robot_states_in,
    split_robot_states,
)

QUEUE_SIZE = 256
LIVE_KEYS = frozenset({keys.CAMERA_FRAME, ESTIMATE_SOURCE, *FRAME_SOURCES})
STATE_PERIOD_NS = 33_333_333


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (port 0: any free one) for ``--live``; ``UserError`` naming it otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise UserError(f"--live {text!r}: expected HOST:PORT, for example 127.0.0.1:8765")
    return host, int(port)


class LiveView:
    """A Foxglove WebSocket server on ``host:port`` and the thread that feeds it; ``port`` is the one it got."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765) -> None:
        import foxglove  # here: the SDK is needed only for a live view
        from foxglove import messages
        from foxglove.channels import FrameTransformChannel, PoseInFrameChannel, RawImageChannel

        self._m = messages
        self._context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name="rtp", host=host, port=port, context=self._context)
        except Exception as exc:  # the SDK's own error type for an address it cannot bind
            raise UserError(f"--live {host}:{port}: cannot start the Foxglove WebSocket server: {exc}") from None
        self.host, self.port = host, int(self.server.port)
        self._tf = FrameTransformChannel("/tf", context=self._context)
        self._estimate = PoseInFrameChannel("/estimate", context=self._context)
        self._image = RawImageChannel("/camera/image", context=self._context)
        self._queue: queue.Queue[tuple[str, bytes] | None] = queue.Queue(QUEUE_SIZE)
        self._next_state_ns: dict[str, int] = {}
        self.dropped = 0
        self.sent = {"tf": 0, "estimate": 0, "image": 0}
        self._thread = threading.Thread(target=self._loop, name="live-view", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def offer(self, key: str, data: bytes) -> None:
        """Hand over one payload of the run (cheap: most keys are ignored here, 1 kHz state is thinned)."""
        if key not in LIVE_KEYS:
            return
        if key in FRAME_SOURCES:
            now = time.monotonic_ns()
            if now < self._next_state_ns.get(key, 0):
                return
            self._next_state_ns[key] = now + STATE_PERIOD_NS
        try:
            self._queue.put_nowait((key, data))
        except queue.Full:
            self.dropped += 1

    def close(self) -> None:
        """Stop the thread and the server."""
        self._queue.put(None)
        self._thread.join(timeout=2.0)
        self.server.stop()

    def _loop(self) -> None:
        while (item := self._queue.get()) is not None:
            try:
                self._send(*item)
            except (WireError, ValueError, KeyError):
                continue  # not what the key should carry: nothing to show

    def _send(self, key: str, data: bytes) -> None:
        m = self._m
        if key in FRAME_SOURCES:
            last = split_robot_states(data)[-1] if robot_states_in(data) > 1 else data  # a batch: its newest
            _seq, t, _q, _qd, position, orientation = robot_state_values(last)
            w, x, y, z = orientation
            self._tf.log(m.FrameTransform(timestamp=_stamp(m, t), parent_frame_id=WORLD,
                                          child_frame_id=FRAME_SOURCES[key],
                                          translation=m.Vector3(x=position[0], y=position[1], z=position[2]),
                                          rotation=m.Quaternion(x=x, y=y, z=z, w=w)), log_time=t)
            self.sent["tf"] += 1
            return
        msg = decode(data)
        if isinstance(msg, Estimate):
            p = msg.position
            if not all(math.isfinite(v) for v in p):
                return
            self._estimate.log(m.PoseInFrame(timestamp=_stamp(m, msg.sample_time_ns), frame_id=CAMERA,
                                             pose=m.Pose(position=m.Vector3(x=p[0], y=p[1], z=p[2]),
                                                         orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))),
                               log_time=msg.sample_time_ns)
            self.sent["estimate"] += 1
        elif isinstance(msg, FrameHeader):
            pixels = bytes(memoryview(data)[FrameHeader.SIZE:])
            self._image.log(m.RawImage(timestamp=_stamp(m, msg.sample_time_ns), frame_id=CAMERA, width=msg.width,
                                       height=msg.height, encoding="mono8", step=msg.stride, data=pixels),
                            log_time=msg.sample_time_ns)
            self.sent["image"] += 1


def _stamp(m, t_ns: int):
    t_ns = max(int(t_ns), 0)
    return m.Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000)
