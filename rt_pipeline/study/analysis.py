"""What a run shows, from its recording: the numbers of Tables 5-1 to 5-4 and the figures of Figs. 5-5 to 5-8.

Estimation error = estimate - ground truth, with the ground truth the lab's (Section 5.1: the robots' forward
kinematics from their encoders, ``rtp/puma/state`` and ``rtp/two_link/state``), interpolated to each frame's
exposure time. Also: the tracking error in pixels against the marker's true projection (real camera pose and
true intrinsics: ``rtp/puma/truth``, ``rtp/two_link/truth``, camera.K_c_true), and the velocity error of the
twists the PUMA sent against the real camera's (``rtp/puma/true_velocity``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rt_pipeline.core.metrics import rms_per_axis, time_to_converge
from rt_pipeline.io.recorder import Recording
from rt_pipeline.nodes.truth import quaternion_matrix


def _interp_states(records: list[dict], t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 3) and rotations (n, 3, 3) of RobotState records interpolated to t_ns."""
    t = np.array([r["sample_time_ns"] for r in records], dtype=float)
    p = np.array([r["position"] for r in records])
    q = np.array([r["orientation"] for r in records])
    pos = np.column_stack([np.interp(t_ns, t, p[:, i]) for i in range(3)])
    quat = np.column_stack([np.interp(t_ns, t, q[:, i]) for i in range(4)])
    return pos, quaternion_matrix(quat)


def relative_position(camera: list[dict], target: list[dict], t_ns: np.ndarray) -> np.ndarray:
    """r_obj/cam = R^T (r_obj - r_cam) at t_ns, from camera and target state records."""
    if not camera or not target:
        return np.full((len(t_ns), 3), np.nan)
    cam, R = _interp_states(camera, t_ns)
    obj, _ = _interp_states(target, t_ns)
    return np.einsum("nji,nj->ni", R, obj - cam)


@dataclass
class RunAnalysis:
    experiment: str
    mode: str
    seed: int
    t_s: np.ndarray  # frame exposure times, s from the first frame
    estimate: np.ndarray
    truth: np.ndarray
    valid: np.ndarray
    velocity_t_s: np.ndarray
    velocity_received: np.ndarray
    settle_s: float
    duration_s: float
    thesis_rms_m: tuple[float, float, float] | None
    tracking_rms_px: float
    velocity_rms_mps: float
    frames: dict
    velocity_messages: dict
    loops: dict
    recording: str
    latency_us: dict

    @property
    def error(self) -> np.ndarray:
        return self.estimate - self.truth

    @property
    def rms_m(self) -> np.ndarray:
        e = np.where(self.valid[:, None], self.error, np.nan)
        return rms_per_axis(self.t_s, e, self.settle_s)

    def time_to(self, threshold_m: float) -> float:
        e = np.linalg.norm(np.where(self.valid[:, None], self.error, np.inf), axis=1)
        return time_to_converge(self.t_s, e, threshold_m)

    def summary(self) -> dict:
        rms = self.rms_m
        thesis = self.thesis_rms_m or (math.nan,) * 3
        err = np.linalg.norm(self.error[self.valid], axis=1) if np.any(self.valid) else np.array([math.nan])
        return {
            "experiment": self.experiment, "mode": self.mode, "seed": self.seed,
            "duration_s": self.duration_s, "settle_s": self.settle_s,
            "rms_m": dict(zip("xyz", map(float, rms), strict=True)),
            "thesis_rms_m": dict(zip("xyz", map(float, thesis), strict=True)),
            "time_to_5cm_s": self.time_to(0.05), "time_to_2cm_s": self.time_to(0.02),
            "initial_error_m": float(err[0]), "final_error_m": float(err[-1]),
            "tracking_rms_px": self.tracking_rms_px, "velocity_rms_mps": self.velocity_rms_mps,
            "frames": self.frames, "velocity_messages": self.velocity_messages, "loops": self.loops,
            "latency_us": self.latency_us, "recording": self.recording,
        }


def analyse(rec: Recording) -> RunAnalysis:
    cfg = rec.config
    run = rec.run
    topics = rec.topics
    estimates = topics.get("rtp/observer/estimate", [])
    if not estimates:
        raise ValueError(f"{rec.path}: no estimates recorded (did the workstation run?)")
    t_ns = np.array([e["sample_time_ns"] for e in estimates], dtype=float)
    estimate = np.array([e["position"] for e in estimates], dtype=float)
    valid = np.array([e["status"] >= 0 and not (e["flags"] & 2) and math.isfinite(e["position"][2])
                      for e in estimates])
    truth = relative_position(topics.get("rtp/puma/state", []), topics.get("rtp/two_link/state", []), t_ns)
    t_s = (t_ns - t_ns[0]) / 1e9
    # tracking error against the true projection (real camera, true intrinsics)
    exact = relative_position(topics.get("rtp/puma/truth", []), topics.get("rtp/two_link/truth", []), t_ns)
    K = np.array(cfg["camera"]["K_c_true"])
    pixel_true = (exact / exact[:, 2:3]) @ K.T
    pixel = np.array([e["pixel"] for e in estimates], dtype=float)
    tracked = np.all(np.isfinite(pixel), axis=1)
    d = pixel[tracked] - pixel_true[tracked, :2]
    tracking_rms = float(np.sqrt(np.mean(np.sum(d**2, axis=1)))) if d.size else math.nan
    # velocity error: what the PUMA sent against the real camera's twist, sample by sample
    sent = {r["seq"]: r for r in topics.get("rtp/puma/velocity", [])}
    true_v = {r["seq"]: r for r in topics.get("rtp/puma/true_velocity", [])}
    common = sorted(set(sent) & set(true_v))
    if common:
        dv = np.array([np.subtract(sent[s]["v_c"], true_v[s]["v_c"]) for s in common])
        velocity_rms = float(np.sqrt(np.mean(np.sum(dv**2, axis=1))))
    else:
        velocity_rms = math.nan
    received = topics.get("rtp/workstation/velocity", [])
    vt = np.array([(r["sample_time_ns"] - t_ns[0]) / 1e9 for r in received])
    vr = np.array([[*r["v_c"], *r["omega"]] for r in received]) if received else np.zeros((0, 6))
    latency_us = _latencies(estimates)
    frames_rendered = len(topics.get("rtp/camera/frame", []))
    counters = run.get("counters", {})
    thesis = cfg.get("thesis")
    return RunAnalysis(
        experiment=cfg["experiment"]["id"], mode=run.get("mode", "?"), seed=int(run.get("seed", 0)),
        t_s=t_s, estimate=estimate, truth=truth, valid=valid, velocity_t_s=vt, velocity_received=vr,
        settle_s=float(cfg["experiment"]["settle_s"]), duration_s=float(cfg["experiment"]["duration_s"]),
        thesis_rms_m=tuple(thesis["rms_m"]) if thesis else None, tracking_rms_px=tracking_rms,
        velocity_rms_mps=velocity_rms,
        frames={"rendered": frames_rendered, "received": counters.get("frames_received", len(estimates)),
                "tracked": int(np.sum(tracked)), "lost": int(np.sum(~tracked))},
        velocity_messages={"sent": len(sent), "received": len(received),
                           "crc_errors": counters.get("crc_errors", 0), "gaps": counters.get("sequence_gaps", 0)},
        loops=run.get("loops", {}), recording=str(rec.path), latency_us=latency_us,
    )


def _latencies(estimates: list[dict]) -> dict:
    """Per-frame stages on the workstation's clock (one machine: the same CLOCK_MONOTONIC as the camera's):
    exposure mid-time -> frame received -> track done -> estimate published, in microseconds."""
    rows = [e for e in estimates if e.get("published_ns")]
    if not rows:
        return {}

    def stats(values: list[float]) -> dict:
        a = np.asarray(values, dtype=float)
        return {"n": int(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
                "max": float(a.max())}

    return {
        "frame": stats([(e["received_ns"] - e["sample_time_ns"]) / 1e3 for e in rows]),
        "track": stats([(e["tracked_ns"] - e["received_ns"]) / 1e3 for e in rows]),
        "publish": stats([(e["published_ns"] - e["tracked_ns"]) / 1e3 for e in rows]),
        "end_to_end": stats([(e["published_ns"] - e["sample_time_ns"]) / 1e3 for e in rows]),
    }


def report_text(analysis: RunAnalysis) -> str:
    s = analysis.summary()
    rms, thesis = s["rms_m"], s["thesis_rms_m"]
    lines = [
        f"{s['experiment']} ({s['mode']}, seed {s['seed']}): {s['frames']['tracked']} of "
        f"{s['frames']['received']} frames tracked, {s['velocity_messages']['received']} velocities received",
        f"{'':16s}{'x':>9s}{'y':>9s}{'z':>9s}",
        f"{'RMS t>={:.0f}s (m)'.format(s['settle_s']):16s}" + "".join(f"{rms[k]:9.4f}" for k in "xyz"),
        f"{'thesis (m)':16s}" + "".join(f"{thesis[k]:9.4f}" for k in "xyz"),
        f"|e| from {s['initial_error_m']:.3f} m to {s['final_error_m']:.4f} m; below 5 cm from "
        f"{s['time_to_5cm_s']:.2f} s, below 2 cm from {s['time_to_2cm_s']:.2f} s (nan: not by the end)",
        f"tracking error {s['tracking_rms_px']:.3f} px RMS; sent velocity error {s['velocity_rms_mps'] * 1e3:.2f} "
        f"mm/s RMS",
    ]
    lat = s["latency_us"]
    if lat and s["mode"] == "realtime":
        lines.append("latency (us, p50 / p99): " + ", ".join(
            f"{name} {lat[name]['p50']:.0f} / {lat[name]['p99']:.0f}"
            for name in ("frame", "track", "publish", "end_to_end")) + " (frame: exposure mid-time to received)")
    return "\n".join(lines)
