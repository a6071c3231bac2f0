"""The end-of-run verdict: did the run do its job?

``ok``: every check of ``[verdict]`` (``experiment.config.VerdictConfig``) holds. ``failed``: the run produced
nothing to judge an estimate by: no frame received, no frame tracked, no velocity received, no estimate, or it
stopped early. ``degraded``: it produced estimates, but fewer frames were tracked than ``min_tracked_share``, more
had stale velocities than ``max_stale_share``, estimates were held or the estimator restarted beyond the limits,
a real-time loop missed more than ``max_missed_per_1000`` of its periods, frames arrived later than
``max_frame_latency_periods`` frame periods (p99), the tracking error exceeded ``max_tracking_rms_px``, the
recording was cut short, or the motion makes the depth too weakly observable to converge within the run.

Exit statuses of ``rtp run`` and ``rtp report`` (``EXIT_STATUS``): 0 ok, 1 failed, 3 degraded (0 with
``--accept-degraded``); 2 is kept for a bad command line, config or file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rt_pipeline.experiment.config import VerdictConfig

OK, DEGRADED, FAILED = "ok", "degraded", "failed"
#: the exit status of a run with each verdict
EXIT_STATUS = {OK: 0, FAILED: 1, DEGRADED: 3}


@dataclass(frozen=True)
class RunFacts:
    """What the verdict looks at; counts are frames unless named otherwise."""

    mode: str
    frame_rate_hz: float
    frames_received: int
    frames_tracked: int
    estimates: int  # frames with a usable estimate
    velocities_received: int
    stale: int
    held: int
    restarts: int
    loops: dict = field(default_factory=dict)  # name -> {"missed": n, "ticks": n}
    frame_latency_p99_us: float | None = None
    tracking_rms_px: float | None = None
    truncated: str = ""
    failure: str = ""
    too_slow: str = ""  # the convergence prediction's text when the motion is too weakly observable


@dataclass(frozen=True)
class Verdict:
    status: str
    reasons: tuple[str, ...]

    @property
    def exit_status(self) -> int:
        return EXIT_STATUS[self.status]

    def text(self) -> str:
        return f"verdict: {self.status}" + (f" ({'; '.join(self.reasons)})" if self.reasons else "")

    def to_dict(self) -> dict:
        return {"verdict": self.status, "reasons": list(self.reasons)}


def judge(facts: RunFacts, limits: VerdictConfig) -> Verdict:
    """The verdict of a run (module docstring): failed reasons first; otherwise every degraded reason."""
    failed = _failed(facts)
    if failed:
        return Verdict(FAILED, tuple(failed + _degraded(facts, limits)))
    degraded = _degraded(facts, limits)
    return Verdict(DEGRADED if degraded else OK, tuple(degraded))


def _failed(f: RunFacts) -> list[str]:
    out = []
    if f.failure:
        out.append(f"the run stopped early: {f.failure}")
    if f.frames_received == 0:
        out.append("no frame received")
    elif f.frames_tracked == 0:
        out.append(f"no frame tracked (of {f.frames_received} received)")
    if f.velocities_received == 0:
        out.append("no velocity received (is the serial link connected?)")
    if f.estimates == 0 and f.frames_tracked > 0:
        out.append("no estimate")
    return out


def _share(n: int, of: int) -> float:
    return n / of if of else 0.0


def _degraded(f: RunFacts, v: VerdictConfig) -> list[str]:
    out = []
    n = f.frames_received
    if n and f.frames_tracked and _share(f.frames_tracked, n) < v.min_tracked_share:
        out.append(f"{f.frames_tracked} of {n} frames tracked ({_share(f.frames_tracked, n):.1%}, "
                   f"below verdict.min_tracked_share {v.min_tracked_share:.0%})")
    if n and _share(f.stale, n) > v.max_stale_share:
        out.append(f"{f.stale} of {n} frames with stale velocities ({_share(f.stale, n):.1%}, above "
                   f"verdict.max_stale_share {v.max_stale_share:.0%})")
    if f.held > v.max_held_frames:
        out.append(f"{f.held} frames held (verdict.max_held_frames {v.max_held_frames})")
    if f.restarts > v.max_restarts:
        out.append(f"{f.restarts} estimator restarts (verdict.max_restarts {v.max_restarts})")
    for name, loop in sorted(f.loops.items()):
        missed = int(loop.get("missed", 0))
        periods = int(loop.get("periods", loop.get("ticks", 0)))  # what was due: ticks, or the camera's frames
        per_1000 = 1000.0 * missed / periods if periods else 0.0
        if per_1000 > v.max_missed_per_1000:
            out.append(f"{name} loop missed {missed} of {periods} {loop.get('unit', 'periods')} ({per_1000:.1f} per "
                       f"1000, above verdict.max_missed_per_1000 {v.max_missed_per_1000:g})")
    bound_us = v.max_frame_latency_periods * 1e6 / f.frame_rate_hz
    if f.frame_latency_p99_us is not None and f.frame_latency_p99_us > bound_us:
        out.append(f"frames arrived late: p99 {f.frame_latency_p99_us / 1e3:.1f} ms after exposure (above "
                   f"{v.max_frame_latency_periods:g} frame periods, {bound_us / 1e3:.0f} ms: "
                   "verdict.max_frame_latency_periods)")
    if f.tracking_rms_px is not None and math.isfinite(f.tracking_rms_px) and f.tracking_rms_px > v.max_tracking_rms_px:
        out.append(f"tracking error {f.tracking_rms_px:.2f} px RMS (above verdict.max_tracking_rms_px "
                   f"{v.max_tracking_rms_px:g})")
    if f.truncated:
        out.append(f"the recording is cut short ({f.truncated}): the report covers what it holds")
    if f.too_slow:
        out.append(f"the depth is weakly observable on this motion: {f.too_slow}")
    return out
