"""``rtp replay``: the workstation's stages again, on a recording's frames and received velocities.

The recording holds every frame (lossless) and every velocity sample as the workstation received it, and each
estimate says how many velocity samples the workstation had taken in when it processed its frame
(``Estimate.velocities_used``). Replay feeds a fresh workstation the same inputs in the same order, so with the
recorded gains it reproduces the estimates exactly; with other gains (``--gains``, ``--beta``) it shows what
they would have done on the very same measurements.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rt_pipeline.config import config_from_dict
from rt_pipeline.experiment import make_gains
from rt_pipeline.io.recorder import Recording
from rt_pipeline.nodes.workstation import FrameRecord, Workstation
from rt_pipeline.rt.lockstep import MemoryBus
from rt_pipeline.wire.messages import FrameHeader
from rt_pipeline.wire.velocity_frame import VelocitySample


class _Queue:
    def __init__(self) -> None:
        self.items: list = []

    def poll(self) -> list:
        items, self.items = self.items, []
        return items


@dataclass
class ReplayResult:
    gains: str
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


def replay(rec: Recording, gains: str = "recorded", beta: float | None = None,
           estimator: str | None = None) -> ReplayResult:
    """The workstation again on the recording. Other gains (``gains``, ``beta``) mean the UIO with those gains
    unless ``estimator`` names another; with nothing changed the recorded estimator runs."""
    import dataclasses

    cfg = config_from_dict(rec.config, f"{rec.path} (rtp.config)")
    if estimator is None and (gains != "recorded" or beta is not None):
        estimator = "uio"
    if estimator is not None:
        cfg = dataclasses.replace(cfg, observer=dataclasses.replace(cfg.observer, estimator=estimator))
    source = rec.run.get("gains", "design") if gains == "recorded" else gains
    matrices = make_gains(cfg, gains=source, beta=beta, find_max_beta=False).matrices
    frames, velocities = _Queue(), _Queue()
    ws = Workstation(cfg, matrices, MemoryBus(), frames, velocities)
    received = rec.topics.get("rtp/workstation/velocity", [])
    samples = [VelocitySample(r["seq"], r["sample_time_ns"], tuple(r["v_c"]), tuple(r["omega"])) for r in received]
    estimates_recorded = rec.topics.get("rtp/observer/estimate", [])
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
    return ReplayResult(source, out, recorded)
