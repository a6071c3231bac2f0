"""The emulated devices' zenoh session: the lab PCs' side of the network (docs/WIRE.md).

Built from the same shared settings as the workstation's bus (``rt_pipeline.wire.qos``): peer mode, loopback
endpoints, multicast scouting off, each stream with its own priority and congestion control. In a secured run
the device joins with its role's zenoh file (``zenoh_config_file``: a client of the run's router, with the
role's user name and password), whose settings win over these (``rt_pipeline.rt.zenoh_config``).

A device's loop never waits on the network. zenoh's BLOCK congestion control (the streams where nothing may be
dropped: state, truth, velocities) makes ``put`` wait while the link's queue is full, for as long as a link is
down; so a BLOCK stream's ``put`` only hands the payload to the session's ``Outbox``, whose thread does the
waiting. The outbox holds up to ``OUTBOX_CAPACITY`` payloads (over a minute of the robots' batched streams): a cut link
shorter than that loses nothing; past it, payloads are dropped and counted (``dropped``). DROP streams (frames,
health) are put directly: zenoh drops rather than waits.
"""

from __future__ import annotations

import collections
import threading

import zenoh

from rt_pipeline.rt.zenoh_config import session_config
from rt_pipeline.wire.qos import session_settings, stream_qos

#: payloads an outbox holds while the network does not take them (a robot puts about 230 a second)
OUTBOX_CAPACITY = 4096


class Outbox:
    """A thread that puts what the loop hands it, in order, so that the loop never blocks (module docstring)."""

    def __init__(self, capacity: int = OUTBOX_CAPACITY) -> None:
        self.capacity = capacity
        self.dropped = 0
        self._queue: collections.deque = collections.deque()
        self._ready = threading.Condition()
        self._closing = False
        self._thread = threading.Thread(target=self._send, name="outbox", daemon=True)
        self._thread.start()

    def put(self, publisher: zenoh.Publisher, payload: bytes) -> None:
        with self._ready:
            if len(self._queue) >= self.capacity:
                self.dropped += 1
                return
            self._queue.append((publisher, payload))
            self._ready.notify()

    def _send(self) -> None:
        while True:
            with self._ready:
                while not self._queue and not self._closing:
                    self._ready.wait()
                if not self._queue:
                    return
                publisher, payload = self._queue.popleft()
            try:
                publisher.put(payload)
            except Exception:  # the session closed under it: what is left cannot go out
                return

    def close(self, timeout_s: float = 2.0) -> int:
        """Send what is queued (for up to ``timeout_s``) and end the thread; the payloads left unsent."""
        with self._ready:
            self._closing = True
            self._ready.notify()
        self._thread.join(timeout=timeout_s)
        return len(self._queue)


class _QueuedPublisher:
    """A BLOCK stream's publisher whose ``put`` goes through the outbox."""

    def __init__(self, publisher: zenoh.Publisher, outbox: Outbox) -> None:
        self.publisher = publisher
        self._outbox = outbox

    def put(self, payload: bytes) -> None:
        self._outbox.put(self.publisher, payload)

    @property
    def matching_status(self) -> zenoh.MatchingStatus:
        return self.publisher.matching_status


class DeviceSession:
    """One zenoh session for a device process; ``publisher(key)`` with the stream's QoS."""

    def __init__(self, connect: tuple[str, ...], listen: tuple[str, ...] = ("tcp/127.0.0.1:0",),
                 mode: str = "peer", zenoh_config_file: str | None = None) -> None:
        self.session = zenoh.open(session_config(session_settings(mode, listen, connect), zenoh_config_file))
        self.outbox = Outbox()
        self.unsent = 0

    def publisher(self, key_expr: str) -> zenoh.Publisher | _QueuedPublisher:
        qos = stream_qos(key_expr)
        publisher = self.session.declare_publisher(
            key_expr, congestion_control=getattr(zenoh.CongestionControl, qos.congestion_control),
            priority=getattr(zenoh.Priority, qos.priority), express=qos.express)
        return _QueuedPublisher(publisher, self.outbox) if qos.congestion_control == "BLOCK" else publisher

    def subscribe_latest(self, key_expr: str, capacity: int = 1) -> zenoh.Subscriber:
        return self.session.declare_subscriber(key_expr, zenoh.handlers.RingChannel(capacity))

    def subscribe_fifo(self, key_expr: str, capacity: int = 4096) -> zenoh.Subscriber:
        return self.session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(capacity))

    def close(self) -> None:
        self.unsent = self.outbox.close()
        self.session.close()
