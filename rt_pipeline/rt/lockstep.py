"""The lockstep runtime: every component in one process, stepped in a fixed order on a simulated clock.

Components talk through ``MemoryBus``, which offers the same calls as ``rt_pipeline.io.bus.Bus`` (publisher
``put(bytes)``, ring and FIFO subscribers with ``try_recv()`` returning samples whose ``payload.to_bytes()``
gives the message), and through ``MemorySerialLink``, a serial line with the wire time of its baud rate.
Messages are the same encoded bytes as in the real-time runtime. Nothing depends on the wall clock or on
thread timing, so a run is exactly repeatable for a seed.

A component is any object with ``name``, ``period_ns`` and ``step(t_ns)``; the runtime calls ``step`` at
``t = k * period_ns`` (k = 0, 1, ...) for every component due, in the order the components were given.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable, Iterable
from typing import Protocol

from rt_pipeline.rt.clock import SimClock


class Component(Protocol):
    name: str
    period_ns: int

    def step(self, t_ns: int) -> None: ...


class MemorySample:
    """A delivered message: ``key_expr`` and ``payload.to_bytes()``, as a zenoh sample. It is its own payload
    (some 40 000 are made per run: one object each, shared by every subscriber)."""

    __slots__ = ("_data", "key_expr")

    def __init__(self, key_expr: str, data: bytes) -> None:
        self.key_expr = key_expr
        self._data = data

    @property
    def payload(self) -> MemorySample:
        return self

    def to_bytes(self) -> bytes:
        return self._data


class _Subscriber:
    def __init__(self, key_expr: str, capacity: int, latest: bool) -> None:
        self.key_expr = key_expr
        self._items: collections.deque = collections.deque(maxlen=capacity if latest else None)
        self.capacity = capacity
        self.latest = latest
        self.dropped = 0

    def _deliver(self, sample: MemorySample) -> None:
        if not self.latest and len(self._items) >= self.capacity:
            self.dropped += 1  # a real FIFO would block zenoh; in lockstep it is a sizing bug: count it
            return
        self._items.append(sample)

    def try_recv(self) -> MemorySample | None:
        return self._items.popleft() if self._items else None

    def undeclare(self) -> None:
        self._items.clear()


class _Publisher:
    def __init__(self, bus: MemoryBus, key_expr: str) -> None:
        self._bus = bus
        self.key_expr = key_expr

    def put(self, data: bytes) -> None:
        self._bus.deliver(self.key_expr, bytes(data))

    def undeclare(self) -> None:
        pass


def _matches(pattern: str, key: str) -> bool:
    """zenoh-style key matching for the patterns this project uses: ``*`` is one chunk, ``**`` any chunks."""
    p, k = pattern.split("/"), key.split("/")
    if "**" in p:
        i = p.index("**")
        head, tail = p[:i], p[i + 1:]
        return len(k) >= len(head) + len(tail) and all(
            a in ("*", b) for a, b in zip(head + tail, k[:len(head)] + k[len(k) - len(tail):], strict=True))
    return len(p) == len(k) and all(a in ("*", b) for a, b in zip(p, k, strict=True))


class MemoryBus:
    """In-memory publish/subscribe with the subset of ``Bus``'s interface the components use."""

    def __init__(self) -> None:
        self._subscribers: list[_Subscriber] = []
        self._routes: dict[str, list[_Subscriber]] = {}  # key -> its subscribers, built on first use
        self.published: collections.Counter[str] = collections.Counter()
        self.log: list[tuple[str, bytes]] | None = None  # set to [] to record every message (tests)
        #: called with (key, bytes) for every message as it is published (the lockstep recorder: its log time is
        #: the tick's, as for a subscriber drained at the end of the tick, without the queue)
        self.tap: Callable[[str, bytes], None] | None = None

    def publisher(self, key_expr: str) -> _Publisher:
        return _Publisher(self, key_expr)

    def subscribe_latest(self, key_expr: str, capacity: int = 1) -> _Subscriber:
        sub = _Subscriber(key_expr, capacity, latest=True)
        self._subscribers.append(sub)
        self._routes.clear()
        return sub

    def subscribe_fifo(self, key_expr: str, capacity: int = 4096) -> _Subscriber:
        sub = _Subscriber(key_expr, capacity, latest=False)
        self._subscribers.append(sub)
        self._routes.clear()
        return sub

    def wait_matched(self, publisher: _Publisher, timeout_s: float = 0.0) -> bool:
        return any(_matches(s.key_expr, publisher.key_expr) for s in self._subscribers)

    def deliver(self, key_expr: str, data: bytes) -> None:
        self.published[key_expr] += 1
        if self.log is not None:
            self.log.append((key_expr, data))
        if self.tap is not None:
            self.tap(key_expr, data)
        route = self._routes.get(key_expr)
        if route is None:
            route = self._routes[key_expr] = [s for s in self._subscribers if _matches(s.key_expr, key_expr)]
        if route:
            sample = MemorySample(key_expr, data)
            for sub in route:
                sub._deliver(sample)

    def close(self) -> None:
        self._subscribers.clear()
        self._routes.clear()


class MemorySerialLink:
    """A serial line in simulated time: bytes written at t arrive after their wire time at ``baudrate`` (8N1),
    one frame after the other, as on a real cable (``baudrate=None``: no delay)."""

    def __init__(self, clock: SimClock, baudrate: int | None = 115200) -> None:
        self._clock = clock
        self.baudrate = baudrate
        self._in_flight: collections.deque[tuple[int, bytes]] = collections.deque()
        self._line_free_ns = 0
        self.bytes_written = 0

    def write(self, data: bytes) -> int:
        now = self._clock.now_ns()
        if self.baudrate:
            start = max(now, self._line_free_ns)
            arrival = start + len(data) * 10 * 1_000_000_000 // self.baudrate
            self._line_free_ns = arrival
        else:
            arrival = now
        self._in_flight.append((arrival, bytes(data)))
        self.bytes_written += len(data)
        return len(data)

    def read_arrived(self) -> list[tuple[int, bytes]]:
        """Chunks whose last byte has arrived by now, with their arrival times."""
        now = self._clock.now_ns()
        out = []
        while self._in_flight and self._in_flight[0][0] <= now:
            out.append(self._in_flight.popleft())
        return out


class LockstepRuntime:
    """Step components in a fixed order on a ``SimClock`` until ``until_ns``."""

    def __init__(self, components: Iterable[Component], clock: SimClock | None = None) -> None:
        self.components = list(components)
        if not self.components:
            raise ValueError("a lockstep run needs at least one component")
        for c in self.components:
            if c.period_ns <= 0:
                raise ValueError(f"component {c.name!r} has a non-positive period {c.period_ns}")
        self.clock = clock or SimClock()
        self.tick_ns = math.gcd(*(c.period_ns for c in self.components))
        self.steps: collections.Counter[str] = collections.Counter()

    def run(self, until_ns: int) -> None:
        """Run every step with t < until_ns (the clock ends at until_ns)."""
        clock = self.clock
        t = clock.now_ns()
        while t < until_ns:
            for c in self.components:
                if t % c.period_ns == 0:
                    c.step(t)
                    self.steps[c.name] += 1
            t += self.tick_ns
            clock.sleep_until(t)
