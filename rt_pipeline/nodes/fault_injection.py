"""Faults injected at the workstation's inputs, on a schedule in experiment time (deterministic, lockstep or real
time): velocity samples lost (a pulled serial cable), and camera frames dropped, black, of the wrong size, or
without the marker (out of view). Each wraps an input's ``poll()`` and counts exactly what it did, so a test can
reconcile the workstation's counters with it.

A plan is a tuple of ``Fault(kind, start_s, end_s)``; kinds: "velocity_dropout", "frame_drop", "black_frame",
"resolution", "marker_out_of_view". The last is physical, not a transport fault: the camera device renders the
scene without the marker in that window (the lockstep runner hands the plan to it in its config, key "faults").
"""

from __future__ import annotations

import dataclasses
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

VELOCITY_KINDS = ("velocity_dropout",)
FRAME_KINDS = ("frame_drop", "black_frame", "resolution")
SCENE_KINDS = ("marker_out_of_view",)


@dataclass(frozen=True)
class Fault:
    kind: str
    start_s: float
    end_s: float

    def __post_init__(self) -> None:
        kinds = VELOCITY_KINDS + FRAME_KINDS + SCENE_KINDS
        if self.kind not in kinds:
            raise ValueError(f"unknown fault kind {self.kind!r}; one of {kinds}")
        if not self.end_s > self.start_s:
            raise ValueError(f"fault {self.kind}: end {self.end_s} s is not after start {self.start_s} s")

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s


def _active(plan: tuple[Fault, ...], t_s: float, kinds: tuple[str, ...]) -> str | None:
    for f in plan:
        if f.kind in kinds and f.active(t_s):
            return f.kind
    return None


class FaultyVelocities:
    """Drops the velocity samples whose sample time falls in a "velocity_dropout" window."""

    def __init__(self, inner, plan: tuple[Fault, ...], epoch_ns: int) -> None:
        self.inner = inner
        self.decoder = inner.decoder
        self.plan = plan
        self.epoch_ns = epoch_ns
        self.injected: Counter[str] = Counter()

    def poll(self) -> list:
        out = []
        for sample, received in self.inner.poll():
            if _active(self.plan, (sample.sample_time_ns - self.epoch_ns) / 1e9, VELOCITY_KINDS):
                self.injected["velocity_dropout"] += 1
                continue
            out.append((sample, received))
        return out


class FaultyFrames:
    """Alters or drops the frames whose exposure time falls in a camera fault's window."""

    def __init__(self, inner, plan: tuple[Fault, ...], epoch_ns: int) -> None:
        self.inner = inner
        self.plan = plan
        self.epoch_ns = epoch_ns
        self.injected: Counter[str] = Counter()

    def poll(self) -> list:
        out = []
        for record in self.inner.poll():
            kind = _active(self.plan, (record.header.sample_time_ns - self.epoch_ns) / 1e9, FRAME_KINDS)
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


def schedule_text(plan: tuple[Fault, ...]) -> str:
    """The plan as a ``faults.schedule`` string of the config."""
    return "; ".join(f"{f.kind} {f.start_s!r} {f.end_s!r}" for f in plan)


def plan_from_config(cfg) -> tuple[Fault, ...]:
    from rt_pipeline.config import parse_fault_schedule

    return tuple(Fault(*entry) for entry in parse_fault_schedule(cfg.faults.schedule))
