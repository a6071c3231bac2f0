"""The fault schedule of a config (``faults.schedule``): faults at the workstation's inputs and in the scene, in
experiment time. Read by the config loader (to validate it), by the fault injectors (``rt_pipeline.faults``) and
by the emulated camera (``marker_out_of_view``), so it is parsed here only. Pure.

Text form: entries ``kind start_s end_s`` separated by ``;``, e.g. ``"black_frame 4.0 4.3; velocity_dropout 6 6.5"``.
Kinds: ``velocity_dropout`` (velocity samples lost, a pulled serial cable); ``frame_drop``, ``black_frame``,
``resolution`` (frames lost, black, or of half the size); ``marker_out_of_view`` (the scene is rendered without
the marker). A fault is active for start_s <= t < end_s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

VELOCITY_KINDS = ("velocity_dropout",)
FRAME_KINDS = ("frame_drop", "black_frame", "resolution")
SCENE_KINDS = ("marker_out_of_view",)
FAULT_KINDS = VELOCITY_KINDS + FRAME_KINDS + SCENE_KINDS


@dataclass(frozen=True)
class Fault:
    """One scheduled fault: ``kind`` active over [start_s, end_s) of experiment time."""

    kind: str
    start_s: float
    end_s: float

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r}; one of {FAULT_KINDS}")
        if not (math.isfinite(self.start_s) and math.isfinite(self.end_s) and self.end_s > self.start_s):
            raise ValueError(f"fault {self.kind}: end {self.end_s} s is not after start {self.start_s} s")

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s


def parse_fault_schedule(text: str) -> tuple[Fault, ...]:
    """The faults of a schedule's text (module docstring); ValueError naming the bad entry."""
    out = []
    for entry in filter(None, (e.strip() for e in text.split(";"))):
        parts = entry.split()
        if len(parts) != 3 or parts[0] not in FAULT_KINDS:
            raise ValueError(f"entry {entry!r}: expected 'kind start_s end_s' with kind one of {FAULT_KINDS}")
        try:
            start, end = float(parts[1]), float(parts[2])
        except ValueError:
            raise ValueError(f"entry {entry!r}: start and end must be numbers (s)") from None
        if not (math.isfinite(start) and math.isfinite(end) and end > start):
            raise ValueError(f"entry {entry!r}: the end must be after the start")
        out.append(Fault(parts[0], start, end))
    return tuple(out)


def schedule_text(plan: tuple[Fault, ...]) -> str:
    """The text form of a plan (``parse_fault_schedule`` reads it back exactly)."""
    return "; ".join(f"{f.kind} {f.start_s!r} {f.end_s!r}" for f in plan)


def active_kind(plan: tuple[Fault, ...], t_s: float, kinds: tuple[str, ...]) -> str | None:
    """The kind of the first fault of ``kinds`` active at t_s, or None."""
    for f in plan:
        if f.kind in kinds and f.active(t_s):
            return f.kind
    return None
