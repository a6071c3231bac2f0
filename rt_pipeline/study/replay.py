"""The workstation's stages again, on a recording's frames and received velocities (``rtp replay``), and any
estimator on a recording's measurements (``run_on_recording``, what the estimator comparison runs).

The recording holds every frame (lossless) and every velocity sample as the workstation received it, and each
estimate says how many velocity samples the workstation had taken in when it processed its frame
(``Estimate.velocities_used``). Replay feeds a fresh workstation the same inputs in the same order, so with the
recorded estimator it reproduces the estimates exactly; with another (``--estimator``, ``--beta``) it shows what
that one would have done on the very same measurements.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from rt_pipeline.core.vision.tracker import MarkerTracker
from rt_pipeline.experiment.config import ExperimentConfig, config_from_dict
from rt_pipeline.experiment.estimators import gains_description, make_estimator
from rt_pipeline.experiment.tracking import tracker_config
from rt_pipeline.io.recorder import Recording
from rt_pipeline.nodes.inputs import FrameRecord
from rt_pipeline.nodes.workstation import FrameEstimation, Workstation, WorkstationCounters
from rt_pipeline.rt.lockstep import MemoryBus
from rt_pipeline.study.analysis import RunAnalysis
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


def replay(rec: Recording, estimator: str = "recorded", beta: float | None = None) -> ReplayResult:
    """The workstation again on the recording, running ``estimator`` ("recorded": the one the run used; with
    ``beta``, the LMI design at that beta unless another estimator is named)."""
    cfg = config_from_dict(rec.config, f"{rec.path} (rtp.config)")
    if estimator == "recorded":
        estimator = "lmi" if beta is not None else cfg.observer.estimator
    observer = dataclasses.replace(cfg.observer, estimator=estimator)
    if beta is not None:
        observer = dataclasses.replace(observer, beta=beta)
    cfg = dataclasses.replace(cfg, observer=observer)
    frames, velocities = _Queue(), _Queue()
    ws = Workstation(cfg, make_estimator(cfg), MemoryBus(), frames, velocities)
    received = rec.topics.get(keys.WORKSTATION_VELOCITY, [])
    samples = [CameraVelocity(r["seq"], r["sample_time_ns"], tuple(r["v_c"]), tuple(r["omega"])) for r in received]
    estimates_recorded = rec.topics.get(keys.ESTIMATE, [])
    used_by_seq = {e["seq"]: e.get("velocities_used", 0) for e in estimates_recorded}
    fed = 0
    out = []
    for meta, image in rec.frames():
        need = used_by_seq.get(meta["seq"], fed)
        if need > fed:
            velocities.items = [(s, 0) for s in samples[fed:need]]
            fed = need
            ws.step(0)
        header = FrameHeader(meta["seq"], meta["sample_time_ns"], image.shape[1], image.shape[0], image.shape[1],
                             FrameHeader.GREY8, meta.get("exposure_ns", 0))
        estimate = ws.process(FrameRecord(header, image, 0))
        out.append((estimate.sample_time_ns, estimate.position))
    recorded = [(e["sample_time_ns"], tuple(e["position"])) for e in estimates_recorded]
    return ReplayResult(estimator, gains_description(cfg), out, recorded)


@dataclass
class EstimatorRun:
    """An estimator's estimates on a recording's measurements (``run_on_recording``)."""

    name: str
    t_s: np.ndarray  # frame times from the first tracked frame
    position: np.ndarray  # (n, 3), NaN before the first tracked frame
    update_us: float  # median compute time per frame

    def scored(self, recorded: RunAnalysis) -> RunAnalysis:
        """The recording's analysis with this estimator's estimates in place of the workstation's."""
        return dataclasses.replace(recorded, estimate=self.position,
                                   valid=np.all(np.isfinite(self.position), axis=1))


def run_on_recording(rec: Recording, cfg: ExperimentConfig, name: str, pixels=None,
                     velocities: list[dict] | None = None) -> EstimatorRun:
    """The estimator ``name`` on the recording's own measurements, by the workstation's rules
    (``FrameEstimation``): the tracked pixel of each frame (the tracker is deterministic, so these are exactly
    what the workstation measured), normalised through the configured Kc, and the velocity samples the
    workstation had received by then (``Estimate.velocities_used``). Much faster than ``replay``: no tracking.

    ``pixels`` (one [u, v] per estimate) and ``velocities`` (records like ``rtp/workstation/velocity``'s) replace
    the recorded ones, e.g. by the true projection or the true twist (``benchmarks/bias_breakdown.py``)."""
    estimator = make_estimator(cfg, name)
    tracker = MarkerTracker(tracker_config(cfg), np.array(cfg.camera.K_c))
    if velocities is None:
        velocities = rec.topics.get(keys.WORKSTATION_VELOCITY, [])
    counters = WorkstationCounters()
    estimation = FrameEstimation(estimator, cfg.observer, counters)
    fed = 0
    out, times = [], []
    for k, e in enumerate(rec.topics.get(keys.ESTIMATE, [])):
        while fed < min(e.get("velocities_used", 0), len(velocities)):
            v = velocities[fed]
            estimation.add_velocity(CameraVelocity(v["seq"], v["sample_time_ns"], tuple(v["v_c"]), tuple(v["omega"])))
            fed += 1
        t_ns = e["sample_time_ns"]
        y = None
        if not e["flags"] & Estimate.FLAG_NO_MEASUREMENT:
            y = tracker.normalise(*(e["pixel"] if pixels is None else pixels[k]))
        estimation.estimate(t_ns, y)
        times.append(t_ns)
        out.append(estimator.position if estimation.t_first_ns is not None else (np.nan,) * 3)
    t0 = estimation.t_first_ns if estimation.t_first_ns is not None else 0
    costs = counters.observer_us
    return EstimatorRun(name, (np.array(times, dtype=float) - t0) / 1e9, np.array(out, dtype=float),
                        float(np.median(costs)) if costs else float("nan"))
