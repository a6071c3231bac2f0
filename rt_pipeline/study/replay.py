"""The workstation's stages again, on a recording's frames and received velocities (``rtp replay``), and any
estimator on a recording's measurements (``run_on_recording``, what the estimator comparison runs).

The recording holds every frame (lossless) and every velocity sample as the workstation received it, and each
estimate says how many velocity samples the workstation had taken in when it processed its frame
(``Estimate.velocities_used``). Replay feeds a fresh workstation the same inputs in the same order, so with the
recorded estimator it reproduces the estimates exactly; with another (``--estimator``, ``--beta``) it shows what
that one would have done on the very same measurements.

The frames can come from a frame-source URL instead (``replay(..., frames_url=URL)``, ``rtp replay LOG --frames
URL``): footage (``opencv:FILE``, ``folder:DIR``) read to its end and placed on the run's clock by the same
``FramePacing`` as the workstation's real-time input (``camera.source_pacing``), without sleeping: frame k is
stamped t0_ns + its offset, t0_ns the recording's (``run_t0_ns``), and checked and fitted to the configured size
(``nodes.inputs.open_camera_source``). A frame within half a frame period of a recorded one takes the velocity
samples the workstation had for that one; any other, every sample up to the first at or after its time.
``export_frames`` (``rtp frames``) writes a recording's frames as such footage (PNG files and timestamps.csv,
t_ns since t0_ns), which replays through ``folder:DIR`` to the recording's own estimates.
"""

from __future__ import annotations

import bisect
import dataclasses
import json
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rt_pipeline.errors import FrameSourceError, RecordingError, UserError
from rt_pipeline.experiment.config import ExperimentConfig, config_from_dict
from rt_pipeline.experiment.estimators import gains_description, make_estimator
from rt_pipeline.experiment.tracking import make_tracker
from rt_pipeline.io.frames import PACING_MODES, FolderWriter
from rt_pipeline.io.recorder import Recording
from rt_pipeline.nodes.inputs import FrameRecord, open_camera_source
from rt_pipeline.nodes.workstation import FrameEstimation, Workstation, WorkstationCounters
from rt_pipeline.rt.lockstep import MemoryBus
from rt_pipeline.study.analysis import RunAnalysis, valid_estimates
from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import CameraVelocity, Estimate, FrameHeader


class _Queue:
    def __init__(self) -> None:
        self.items: list = []

    def poll(self) -> list:
        items, self.items = self.items, []
        return items


@dataclass
class ReplayResult:
    estimator: str
    gains: str  # where its gains came from (``experiment.estimators.gains_description``)
    estimates: list[tuple[int, tuple[float, float, float]]]
    recorded: list[tuple[int, tuple[float, float, float]]]
    frames: str = "recording"  # where the frames came from: the recording, or a frame-source URL
    source_books: dict = dataclasses.field(default_factory=dict)  # a URL's: read, errors, out_of_order, resized

    @property
    def max_difference_m(self) -> float:
        a = np.array([p for _, p in self.estimates], dtype=float)
        b = np.array([p for _, p in self.recorded], dtype=float)
        if a.shape != b.shape:
            return float("inf")
        d = np.abs(a - b)
        both_nan = np.isnan(a) & np.isnan(b)
        d[both_nan] = 0.0
        return float(np.nanmax(d)) if d.size else 0.0

    @property
    def identical_to_recorded(self) -> bool:
        return len(self.estimates) == len(self.recorded) and all(
            t1 == t2 and all(x == y or (x != x and y != y) for x, y in zip(p1, p2, strict=True))
            for (t1, p1), (t2, p2) in zip(self.estimates, self.recorded, strict=True))


def replay(rec: Recording, estimator: str = "recorded", beta: float | None = None,
           frames_url: str | None = None, pacing: str | None = None) -> ReplayResult:
    """The workstation again on the recording, running ``estimator`` ("recorded": the one the run used; with
    ``beta``, the LMI design at that beta unless another estimator is named), on the recording's frames or, with
    ``frames_url``, on those of that frame-source URL (module docstring), paced by ``pacing`` (default: the
    recording's ``camera.source_pacing``). ``FrameSourceError`` for a URL that cannot be opened, is refused
    (size, time stamps) or is live."""
    cfg = config_from_dict(rec.config, f"{rec.path} (rtp.config)")
    if pacing is not None:
        if pacing not in PACING_MODES:
            raise UserError(f"pacing {pacing!r} is not one of {', '.join(PACING_MODES)}")
        cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, source_pacing=pacing))
    if estimator == "recorded":
        estimator = "lmi" if beta is not None else cfg.observer.estimator
    observer = dataclasses.replace(cfg.observer, estimator=estimator)
    if beta is not None:
        observer = dataclasses.replace(observer, beta=beta)
    # the recorded samples already carry the times the workstation placed them at
    cfg = dataclasses.replace(cfg, observer=observer, link=dataclasses.replace(cfg.link, sample_clock="sender"))
    frames, velocities = _Queue(), _Queue()
    ws = Workstation(cfg, make_estimator(cfg), MemoryBus(), frames, velocities)
    received = rec.topics.get(keys.WORKSTATION_VELOCITY, [])
    samples = [CameraVelocity(r["seq"], r["sample_time_ns"], tuple(r["v_c"]), tuple(r["omega"])) for r in received]
    estimates_recorded = rec.topics.get(keys.ESTIMATE, [])
    used_by_seq = {e["seq"]: e.get("velocities_used", 0) for e in estimates_recorded}
    books: dict = {}
    if frames_url is not None:
        used_at = _VelocitiesAt(estimates_recorded, samples, round(1e9 / cfg.camera.frame_rate_hz))
        footage = _footage(cfg, frames_url, run_t0_ns(rec), books)
    fed = 0
    out = []
    for meta, image in rec.frames() if frames_url is None else footage:
        need = used_by_seq.get(meta["seq"], fed) if frames_url is None else used_at(meta["sample_time_ns"], fed)
        if need > fed:
            velocities.items = [(s, s.sample_time_ns) for s in samples[fed:need]]  # at their placed times
            fed = need
            ws.step(0)
        header = FrameHeader(meta["seq"], meta["sample_time_ns"], image.shape[1], image.shape[0], image.shape[1],
                             FrameHeader.GREY8, meta.get("exposure_ns", 0))
        estimate = ws.process(FrameRecord(header, image, 0))
        out.append((estimate.sample_time_ns, estimate.position))
    recorded = [(e["sample_time_ns"], tuple(e["position"])) for e in estimates_recorded]
    return ReplayResult(estimator, gains_description(cfg), out, recorded, frames_url or "recording", books)


def run_t0_ns(rec: Recording) -> int:
    """The run's t0_ns (the clock at its t = 0: CLOCK_MONOTONIC in real time, the epoch in lockstep) from its
    "rtp.run" metadata; ``RecordingError`` when it has none."""
    t0 = rec.run.get("t0_ns")
    if not isinstance(t0, int) or isinstance(t0, bool) or t0 <= 0:
        raise RecordingError(f"{rec.path}: no t0_ns in its rtp.run metadata (cut short, or a run that never "
                             "started): its frames' time since the run's start is not known")
    return t0


def export_frames(rec: Recording, folder: str | Path | FolderWriter,
                  on_frame: Callable[[], None] | None = None) -> int:
    """The recording's camera frames into ``folder`` (``io.frames.FolderWriter``, or one already made: lossless
    PNG files and a timestamps.csv of file, t_ns, seq), each frame's t_ns its exposure mid-time minus the run's
    t0_ns (``run_t0_ns``): time since the run's start, the footage's origin that ``FramePacing`` "timestamps"
    takes, so that ``folder:DIR`` replays them on the recording's clock. ``on_frame()`` after each frame; returns
    the number written. ``FrameSourceError`` for a folder that already holds images."""
    t0 = run_t0_ns(rec)
    with folder if isinstance(folder, FolderWriter) else FolderWriter(folder) as writer:
        for meta, image in rec.frames():
            writer.add(image, meta["sample_time_ns"] - t0, meta["seq"])
            if on_frame is not None:
                on_frame()
    return writer.count


def _footage(cfg: ExperimentConfig, url: str, t0_ns: int, books: dict) -> Iterator[tuple[dict, np.ndarray]]:
    """(frame record, image) of the footage at ``url`` to its end, each stamped t0_ns + its ``FramePacing``
    offset and fitted to the configured size; what it read and dropped goes into ``books`` at the end."""
    source, fit, pacing = open_camera_source(cfg, url)
    try:
        if pacing is None:
            raise FrameSourceError(f"{url}: a live camera or stream cannot be replayed; give footage "
                                   "(opencv:FILE, folder:DIR)")
        while True:
            record = source.read()
            if record is None:
                if source.exhausted:
                    return
                continue  # an unreadable frame: counted by the source
            offset = pacing.offset_ns(record.index, record.t_exposure_ns)
            if offset is None:
                continue  # out of order: counted by the pacing
            yield {"seq": record.seq, "sample_time_ns": t0_ns + offset, "exposure_ns": 0}, fit(record.image)
    finally:
        books.update(source.counters, out_of_order=pacing.out_of_order if pacing else 0, resized=fit.resized)
        source.close()


class _VelocitiesAt:
    """How many received velocity samples a frame from a URL takes in: those the workstation had for the recorded
    frame nearest its time, within half a frame period; else every sample up to the first at or after it."""

    def __init__(self, estimates: list[dict], samples: list[CameraVelocity], period_ns: int) -> None:
        self.times = [e["sample_time_ns"] for e in estimates]
        self.used = [e.get("velocities_used", 0) for e in estimates]
        self.sample_times = [s.sample_time_ns for s in samples]
        self.half_ns = period_ns // 2

    def __call__(self, t_ns: int, fed: int) -> int:
        i = bisect.bisect_left(self.times, t_ns)
        near = [j for j in (i - 1, i) if 0 <= j < len(self.times) and abs(self.times[j] - t_ns) <= self.half_ns]
        if near:
            j = min(near, key=lambda j: abs(self.times[j] - t_ns))
            return max(fed, min(self.used[j], len(self.sample_times)))
        need = fed
        while need < len(self.sample_times) and (need == 0 or self.sample_times[need - 1] < t_ns):
            need += 1
        return need


@dataclass
class EstimatorRun:
    """An estimator's estimates on a recording's measurements (``run_on_recording``)."""

    name: str
    t_s: np.ndarray  # frame times from the first tracked frame
    position: np.ndarray  # (n, 3), NaN before the first tracked frame
    update_us: float  # median compute time per frame
    status: np.ndarray  # per frame, as the workstation would have published them
    flags: np.ndarray

    def scored(self, recorded: RunAnalysis) -> RunAnalysis:
        """The recording's analysis with this estimator's estimates in place of the workstation's, counted by
        the analysis's own rule (``valid_estimates``)."""
        return dataclasses.replace(recorded, estimate=self.position, flags=self.flags,
                                   valid=valid_estimates(self.status, self.flags, self.position))


def _replayed(rec: Recording, cfg: ExperimentConfig, name: str, counters: WorkstationCounters, pixels=None,
              velocities: list[dict] | None = None) -> Iterator[tuple[dict, int, int, tuple, tuple, bool]]:
    """Per recorded estimate: (its record, status, flags, x_hat, position, started) of the estimator ``name``
    run by the workstation's rules (``FrameEstimation``, its books in ``counters``) on the recording's
    measurements; ``started``: the estimator has had its first measurement. ``make_estimator``'s errors are
    raised before the first row."""
    estimator = make_estimator(cfg, name)
    tracker = make_tracker(cfg)
    if velocities is None:
        velocities = rec.topics.get(keys.WORKSTATION_VELOCITY, [])
    estimation = FrameEstimation(estimator, cfg.observer, counters)
    fed = 0
    for k, e in enumerate(rec.topics.get(keys.ESTIMATE, [])):
        while fed < min(e.get("velocities_used", 0), len(velocities)):
            v = velocities[fed]
            estimation.add_velocity(CameraVelocity(v["seq"], v["sample_time_ns"], tuple(v["v_c"]), tuple(v["omega"])))
            fed += 1
        y = None
        if not e["flags"] & Estimate.FLAG_NO_MEASUREMENT:
            y = tracker.normalise(*(e["pixel"] if pixels is None else pixels[k]))
        status, flags = estimation.estimate(e["sample_time_ns"], y)
        yield e, status, flags, estimator.x_hat, estimator.position, estimation.t_first_ns is not None


def run_on_recording(rec: Recording, cfg: ExperimentConfig, name: str, pixels=None,
                     velocities: list[dict] | None = None) -> EstimatorRun:
    """The estimator ``name`` on the recording's own measurements, by the workstation's rules
    (``FrameEstimation``): the tracked pixel of each frame (the tracker is deterministic, so these are exactly
    what the workstation measured), normalised through the configured Kc, and the velocity samples the
    workstation had received by then (``Estimate.velocities_used``). Much faster than ``replay``: no tracking.

    ``pixels`` (one [u, v] per estimate) and ``velocities`` (records like ``rtp/workstation/velocity``'s) replace
    the recorded ones, e.g. by the true projection or the true twist (``benchmarks/bias_breakdown.py``)."""
    counters = WorkstationCounters()
    times, out, statuses, flag_bits, t_first = [], [], [], [], None
    for e, status, flags, _, position, started in _replayed(rec, cfg, name, counters, pixels, velocities):
        times.append(e["sample_time_ns"])
        out.append(position if started else (np.nan,) * 3)
        statuses.append(status)
        flag_bits.append(flags)
        if started and t_first is None:
            t_first = e["sample_time_ns"]
    costs = counters.observer_us
    return EstimatorRun(name, (np.array(times, dtype=float) - (t_first or 0)) / 1e9, np.array(out, dtype=float),
                        float(np.median(costs)) if costs else float("nan"), np.array(statuses, dtype=int),
                        np.array(flag_bits, dtype=int))


def with_estimator(rec: Recording, cfg: ExperimentConfig, name: str) -> Recording:
    """The recording as its run would have been with the estimator ``name`` in the workstation: every estimate
    record's x_hat, position, status and flags from ``name`` on the run's measurements (``run_on_recording``),
    and the recorded config and run facts naming it; everything else (frames, tracks, velocities, counters)
    the recording's own. The estimator takes no part in what is measured (the robots, the camera, the tracker
    and the link never read it), so ``analyse`` of this equals the analysis of a run made with ``name`` (in
    lockstep field for field; in real time the timings are the recorded run's), for a tenth of a second instead
    of a run. ``cfg``: the run's resolved config (its Kc)."""
    estimates = []
    for e, status, flags, x_hat, position, _ in _replayed(rec, cfg, name, WorkstationCounters()):
        estimates.append(e | {"x_hat": _as_read(x_hat), "position": _as_read(position), "status": int(status),
                              "flags": int(flags)})
    config = rec.config
    config["observer"] = dict(config["observer"], estimator=name)
    metadata = dict(rec.metadata)
    metadata["rtp.config"] = {"json": json.dumps(config)}
    metadata["rtp.run"] = dict(metadata.get("rtp.run", {}), estimator=json.dumps(name))
    return dataclasses.replace(rec, topics=rec.topics | {keys.ESTIMATE: estimates}, metadata=metadata)


def _as_read(values: tuple) -> list:
    """Numbers as a recording reads them back (JSON: a NaN is null)."""
    return [float(v) if math.isfinite(v) else None for v in values]
