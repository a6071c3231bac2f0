"""Faults injected at the workstation's inputs, on a schedule in experiment time (deterministic, lockstep or real
time): velocity samples lost (a pulled serial cable), and camera frames dropped, black, of the wrong size, or
without the marker (out of view). Each wraps an input's ``poll()`` and counts exactly what it did, so a test can
reconcile the workstation's counters with it.

A plan is a tuple of ``Fault(kind, start_s, end_s)`` (``rt_pipeline.wire.fault_schedule``, the config's
``faults.schedule``). ``marker_out_of_view`` is physical, not a transport fault: the emulated camera renders the
scene without the marker in that window, reading the same schedule from its config.
"""

from __future__ import annotations

import dataclasses
import time
from collections import Counter

import numpy as np

from rt_pipeline.wire.fault_schedule import FRAME_KINDS, VELOCITY_KINDS, Fault, active_kind


class _ScheduledInputs:
    """An input wrapped by the faults of a plan, in experiment time: sample time minus ``epoch_ns``."""

    def __init__(self, inner, plan: tuple[Fault, ...], epoch_ns: int) -> None:
        self.inner = inner
        self.plan = plan
        self.epoch_ns = epoch_ns
        self.injected: Counter[str] = Counter()

    def start(self, t0_ns: int) -> None:
        """The run starts: the schedule's t = 0 is ``t0_ns``."""
        self.epoch_ns = t0_ns

    def _active(self, sample_time_ns: int, kinds: tuple[str, ...]) -> str | None:
        return active_kind(self.plan, (sample_time_ns - self.epoch_ns) / 1e9, kinds)


class FaultyVelocities(_ScheduledInputs):
    """Drops the velocity samples whose sample time falls in a "velocity_dropout" window."""

    def __init__(self, inner, plan: tuple[Fault, ...], epoch_ns: int) -> None:
        super().__init__(inner, plan, epoch_ns)
        self.decoder = inner.decoder

    def poll(self) -> list:
        out = []
        for sample, received in self.inner.poll():
            if self._active(sample.sample_time_ns, VELOCITY_KINDS):
                self.injected["velocity_dropout"] += 1
                continue
            out.append((sample, received))
        return out


class FaultyFrames(_ScheduledInputs):
    """Alters or drops the frames whose exposure time falls in a camera fault's window."""

    def poll(self) -> list:
        out = []
        for record in self.inner.poll():
            kind = self._active(record.header.sample_time_ns, FRAME_KINDS)
            if kind is None:
                out.append(record)
                continue
            self.injected[kind] += 1
            if kind == "frame_drop":
                continue
            # "resolution": the camera switched to a binned mode
            img = np.zeros_like(record.image) if kind == "black_frame" else np.ascontiguousarray(record.image[::2, ::2])
            out.append(dataclasses.replace(record, image=img))
        return out

    def wait(self, timeout_s: float) -> bool:
        if hasattr(self.inner, "wait"):
            return self.inner.wait(timeout_s)
        time.sleep(timeout_s)
        return False
