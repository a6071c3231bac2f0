"""The robots' 1 kHz streams sent in small batches: every sample kept, fewer messages on the bus.

A zenoh put from Python costs far more than the bytes it carries (tens of microseconds of CPU in the sender and
as much again in each receiver), so a robot that puts its state and truth every millisecond spends a good part
of a core on the bus alone. ``StateBatcher`` holds each tick's encoded ``RobotState`` messages and puts them back
to back in one payload (docs/WIRE.md, "Batches"):

- when ``bus.state_batch`` samples are held (1: every sample alone, as a 1 kHz stream without batching);
- at once when a sample is the first at or after the end of a camera exposure, t >= k / f + e / 2 (f the frame
  rate, e the exposure; the experiment's clock): the camera renders frame k as soon as the poses over its
  exposure are in, so a batch never delays a frame;
- on ``flush()``, when the loop ends, so that no sample is held back.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

#: samples per batch at most unless the config says otherwise (bus.state_batch): 50 ms of a 1 kHz stream, so that
#: with a camera of 30 Hz the exposures' ends alone cut the batches (one payload per stream per frame)
DEFAULT_BATCH = 50


class StateBatcher:
    """Batches one message per publisher per tick; ``add(t_ns, *messages)`` once a tick, ``flush()`` at the end.

    ``samples``: the most samples held; ``frame_period_ns`` and ``exposure_end_ns`` (the exposure's end after its
    frame's start, e / 2 with the exposure centred on k / f) set the flush times of the camera's frames; a
    ``frame_period_ns`` of 0 flushes on the count alone."""

    def __init__(self, publishers: Sequence, samples: int = DEFAULT_BATCH, frame_period_ns: int = 0,
                 exposure_end_ns: int = 0) -> None:
        if samples < 1:
            raise ValueError(f"a batch holds at least one sample, not {samples}")
        self._publishers = tuple(publishers)
        self._parts: tuple[list[bytes], ...] = tuple([] for _ in self._publishers)
        self.samples = int(samples)
        self._frame_ns = int(frame_period_ns)
        self._end_ns = int(exposure_end_ns)
        self._next_flush_ns: int | None = None  # the next exposure end, set by the first sample
        self.held = 0
        self.sent = 0  # payloads put per publisher

    @classmethod
    def from_config(cls, publishers: Sequence, config: Mapping) -> StateBatcher:
        """``bus.state_batch`` and the camera's frame rate and exposure from a resolved config (dict)."""
        cam = config.get("camera", {})
        rate = float(cam.get("frame_rate_hz", 0.0))
        frame_ns = round(1e9 / rate) if rate > 0 else 0
        return cls(publishers, int(config.get("bus", {}).get("state_batch", DEFAULT_BATCH)), frame_ns,
                   round(float(cam.get("exposure_s", 0.0)) * 1e9 / 2))

    def add(self, t_ns: int, *messages: bytes) -> None:
        """One tick's messages at experiment time ``t_ns``, one per publisher, in the publishers' order."""
        for parts, message in zip(self._parts, messages, strict=True):
            parts.append(message)
        self.held += 1
        if self.held >= self.samples or self._exposure_ended(t_ns):
            self.flush()

    def _exposure_ended(self, t_ns: int) -> bool:
        if not self._frame_ns:
            return False
        if self._next_flush_ns is None:
            self._next_flush_ns = self._first_end_after(t_ns - 1)
        if t_ns < self._next_flush_ns:
            return False
        self._next_flush_ns = self._first_end_after(t_ns)
        return True

    def _first_end_after(self, t_ns: int) -> int:
        """The first exposure end k f_p + e/2 later than ``t_ns``."""
        k = (t_ns - self._end_ns) // self._frame_ns + 1
        return k * self._frame_ns + self._end_ns

    def flush(self) -> None:
        """Put what is held, one payload per publisher."""
        if not self.held:
            return
        for publisher, parts in zip(self._publishers, self._parts, strict=True):
            publisher.put(parts[0] if len(parts) == 1 else b"".join(parts))
            parts.clear()
        self.held = 0
        self.sent += 1
