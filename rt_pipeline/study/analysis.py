"""What a run shows, from its recording: the numbers of Tables 5-1 to 5-4 and the figures of Figs. 5-5 to 5-8.

Estimation error = estimate - ground truth, with the ground truth the lab's (Section 5.1: the robots' forward
kinematics from their encoders, ``rtp/puma/state`` and ``rtp/two_link/state``), interpolated to each frame's
exposure time. Also: the tracking error in pixels against the marker's true projection (real camera pose and
true intrinsics: ``rtp/puma/truth``, ``rtp/two_link/truth``, camera.K_c_true), and the velocity error of the
twists the PUMA sent against the real camera's (``rtp/puma/true_velocity``).

Every frame that was not a plain estimate is counted (``degraded_frames``: untracked, stale, held, restarted,
clamped, without estimate) with the serial decoder's counters (``serial``), and the run gets its verdict
(``study.verdict``) against the recorded config's ``[verdict]``. Times to 5 cm and 2 cm are taken over the frames
that have an estimate ("from when on the error stays below"); the frames without one are skipped and counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rt_pipeline.core.metrics import rms_per_axis, time_to_converge
from rt_pipeline.errors import EstimatorUnavailableError
from rt_pipeline.experiment.config import config_from_dict
from rt_pipeline.io.recorder import Recording
from rt_pipeline.launch.closed_form import ConvergencePrediction, predict_convergence
from rt_pipeline.nodes.truth import quaternion_matrix
from rt_pipeline.study.verdict import RunFacts, Verdict, judge
from rt_pipeline.wire.messages import Estimate

#: the serial decoder's counters a report shows (``wire.velocity_frame.COUNTER_NAMES`` less frames_ok and bytes)
SERIAL_FAULTS = ("sequence_gaps", "crc_errors", "framing_errors", "duplicates", "reordered", "sequence_jumps",
                 "time_jumps", "resyncs", "non_finite", "out_of_range")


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
    estimator: str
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
    degraded_frames: dict
    serial: dict
    loops: dict
    recording: str
    cpu: dict  # real time: CPU s per s of the measured run, per process and in total (empty in lockstep)
    latency_us: dict
    flags: np.ndarray
    verdict: Verdict
    prediction: ConvergencePrediction | None
    prediction_note: str = ""
    truncated: str = ""
    refused: dict = field(default_factory=dict)
    #: what the error is taken against: "state" (the lab's poses: encoders, nominal mount) or, when a remote
    #: device's state stayed on its host and was not merged in, "truth" (the emulator's true poses)
    truth_source: str = "state"
    kc: dict | None = None  # where the workstation's Kc came from (study.kc.KcChoice), None: not said
    config_kc: tuple | None = None  # the recorded config's camera.K_c

    @property
    def error(self) -> np.ndarray:
        return self.estimate - self.truth

    @property
    def rms_m(self) -> np.ndarray:
        e = np.where(self.valid[:, None], self.error, np.nan)
        return rms_per_axis(self.t_s, e, self.settle_s)

    def time_to(self, threshold_m: float) -> float | None:
        """From when on |e| stays below the threshold, over the frames with an estimate (None: not by the end)."""
        if not np.any(self.valid):
            return None
        e = np.linalg.norm(self.error[self.valid], axis=1)
        t = time_to_converge(self.t_s[self.valid], np.where(np.isfinite(e), e, np.inf), threshold_m)
        return None if math.isnan(t) else t

    def summary(self) -> dict:
        rms = self.rms_m
        err = np.linalg.norm(self.error[self.valid], axis=1) if np.any(self.valid) else np.array([math.nan])
        return {
            "experiment": self.experiment, "mode": self.mode, "seed": self.seed, "estimator": self.estimator,
            **self.verdict.to_dict(),
            "duration_s": self.duration_s, "settle_s": self.settle_s,
            "rms_m": dict(zip("xyz", map(float, rms), strict=True)),
            "thesis_rms_m": dict(zip("xyz", map(float, self.thesis_rms_m), strict=True)) if self.thesis_rms_m
            else None,
            "time_to_5cm_s": self.time_to(0.05), "time_to_2cm_s": self.time_to(0.02),
            "convergence_frames_skipped": int(np.sum(~self.valid)),
            "initial_error_m": float(err[0]), "final_error_m": float(err[-1]),
            "tracking_rms_px": self.tracking_rms_px, "velocity_rms_mps": self.velocity_rms_mps,
            "frames": self.frames, "velocity_messages": self.velocity_messages,
            "degraded_frames": self.degraded_frames, "serial": self.serial, "loops": self.loops,
            "cpu": self.cpu, "latency_us": self.latency_us,
            "prediction": self.prediction.to_dict() if self.prediction else None,
            "truncated": self.truncated, "recording": self.recording, "refused": self.refused,
            "truth_source": self.truth_source, "kc": self.kc,
        }


def valid_estimates(status: np.ndarray, flags: np.ndarray, position: np.ndarray) -> np.ndarray:
    """Which estimates count (a bool per frame): the estimator's status not an error, the frame measured (not
    predicted across a lost track), a finite depth."""
    return (status >= 0) & (flags & Estimate.FLAG_NO_MEASUREMENT == 0) & np.isfinite(position[:, 2])


def analyse(rec: Recording, prediction: ConvergencePrediction | None = None) -> RunAnalysis:
    """The run's numbers, counts and verdict from its recording. ``prediction``: the run's convergence prediction
    if the caller has it (otherwise it is made from the recorded config). A recording whose config does not
    validate raises ``ConfigError``."""
    config = config_from_dict(rec.config, f"{rec.path} (metadata rtp.config)")
    run = rec.run
    topics = rec.topics
    estimates, duplicates = _first_per_seq(topics.get("rtp/observer/estimate", []))
    refused = dict(run.get("refused", {})) | ({"estimates": {"repeated seq": duplicates}} if duplicates else {})
    n = len(estimates)
    t_ns = np.array([e["sample_time_ns"] for e in estimates], dtype=float)
    estimate = np.array([e["position"] for e in estimates], dtype=float).reshape(n, 3)
    flags = np.array([e["flags"] for e in estimates], dtype=int)
    status = np.array([e["status"] for e in estimates], dtype=int)
    valid = valid_estimates(status, flags, estimate)
    truth_from = "state" if topics.get("rtp/puma/state") and topics.get("rtp/two_link/state") else "truth"
    truth = relative_position(topics.get(f"rtp/puma/{truth_from}", []), topics.get(f"rtp/two_link/{truth_from}", []),
                              t_ns)
    t_s = (t_ns - t_ns[0]) / 1e9 if n else t_ns
    pixel = np.array([e["pixel"] for e in estimates], dtype=float).reshape(n, 2)
    tracked = np.all(np.isfinite(pixel), axis=1)
    tracking_rms = _tracking_rms(topics, t_ns, pixel, tracked, np.array(config.camera.K_c_true))
    sent = {r["seq"]: r for r in topics.get("rtp/puma/velocity", [])}
    velocity_rms = _velocity_rms(sent, topics.get("rtp/puma/true_velocity", []))
    received = topics.get("rtp/workstation/velocity", [])
    t_first = t_ns[0] if n else 0.0
    vt = np.array([(r["sample_time_ns"] - t_first) / 1e9 for r in received])
    vr = np.array([[*r["v_c"], *r["omega"]] for r in received]) if received else np.zeros((0, 6))
    latency_us = _latencies(estimates)
    counters = run.get("counters", {})
    books = counters.get("workstation", {})
    decoder = counters.get("decoder", {})
    frames = {"rendered": len(topics.get("rtp/camera/frame", [])),
              "received": int(counters.get("frames_received", n)), "tracked": int(np.sum(tracked)),
              "lost": int(np.sum(~tracked))}
    degraded = {"untracked": int(np.sum(~tracked)),
                "stale": int(np.sum(flags & Estimate.FLAG_VELOCITY_STALE != 0)),
                "held": max(int(np.sum(flags & Estimate.FLAG_HELD != 0)), int(books.get("held_frames", 0))),
                "restarted": max(int(np.sum(flags & Estimate.FLAG_RESTARTED != 0)), int(books.get("restarts", 0))),
                "clamped": int(np.sum(flags & Estimate.FLAG_DEPTH_CLAMPED != 0)),
                "no_estimate": int(np.sum(~valid))}
    serial = {k: int(decoder.get(k, counters.get(k, 0))) for k in SERIAL_FAULTS}
    velocity_messages = {"sent": len(sent), "received": len(received), "crc_errors": serial["crc_errors"],
                         "gaps": serial["sequence_gaps"]}
    note = ""
    if prediction is None:
        try:
            prediction = predict_convergence(config)
        except EstimatorUnavailableError as exc:
            note = f"no convergence prediction: {exc}"
    loops = run.get("loops", {})
    truncated = getattr(rec, "truncated", "")
    mode = run.get("mode", "?")
    facts = RunFacts(
        mode=mode, frame_rate_hz=config.camera.frame_rate_hz, frames_received=frames["received"],
        frames_tracked=frames["tracked"], estimates=int(np.sum(valid)),
        velocities_received=max(len(received), int(counters.get("velocities_received", 0))),
        stale=degraded["stale"], held=degraded["held"], restarts=degraded["restarted"], loops=loops,
        frame_latency_p99_us=latency_us["frame"]["p99"] if latency_us and mode == "realtime" else None,
        tracking_rms_px=tracking_rms if math.isfinite(tracking_rms) else None, truncated=truncated,
        failure=str(run.get("failure", "")), too_slow=prediction.text() if prediction and prediction.too_slow else "")
    return RunAnalysis(
        experiment=config.experiment.id, mode=mode, seed=int(run.get("seed", 0)),
        estimator=str(run.get("estimator", config.observer.estimator)),
        t_s=t_s, estimate=estimate, truth=truth, valid=valid, velocity_t_s=vt, velocity_received=vr,
        settle_s=config.experiment.settle_s, duration_s=config.experiment.duration_s,
        thesis_rms_m=tuple(config.thesis.rms_m) if config.thesis else None, tracking_rms_px=tracking_rms,
        velocity_rms_mps=velocity_rms, frames=frames, velocity_messages=velocity_messages,
        degraded_frames=degraded, serial=serial, loops=loops, recording=str(rec.path), latency_us=latency_us,
        cpu=run.get("cpu", {}), flags=flags, verdict=judge(facts, config.verdict), prediction=prediction,
        prediction_note=note, truncated=truncated, refused=refused, truth_source=truth_from,
        kc=run.get("kc"), config_kc=config.camera.K_c,
    )


def _first_per_seq(estimates: list[dict]) -> tuple[list[dict], int]:
    """The estimates with the first of each ``seq`` (the workstation numbers its estimates; a second one with
    a seq already taken is not its own), in recorded order, and how many were left out."""
    seen: set[int] = set()
    out = []
    for e in estimates:
        if e["seq"] not in seen:
            seen.add(e["seq"])
            out.append(e)
    return out, len(estimates) - len(out)


def _tracking_rms(topics: dict, t_ns: np.ndarray, pixel: np.ndarray, tracked: np.ndarray, K: np.ndarray) -> float:
    """RMS pixel distance of the tracks to the true projection (real camera pose, true intrinsics); NaN
    without ground truth or tracked frames."""
    exact = relative_position(topics.get("rtp/puma/truth", []), topics.get("rtp/two_link/truth", []), t_ns)
    with np.errstate(divide="ignore", invalid="ignore"):
        pixel_true = (exact / exact[:, 2:3]) @ K.T
    d = pixel[tracked] - pixel_true[tracked, :2]
    d = d[np.all(np.isfinite(d), axis=1)]
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1)))) if d.size else math.nan


def _velocity_rms(sent: dict, true_velocity: list[dict]) -> float:
    """RMS of what the PUMA sent against the real camera's twist, sample by sample (NaN without both)."""
    true_v = {r["seq"]: r for r in true_velocity}
    common = sorted(set(sent) & set(true_v))
    if not common:
        return math.nan
    dv = np.array([np.subtract(sent[s]["v_c"], true_v[s]["v_c"]) for s in common])
    return float(np.sqrt(np.mean(np.sum(dv**2, axis=1))))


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


def _num(value: float | None, fmt: str, unit: str = "") -> str:
    """A number for people: ``fmt`` with its unit, or "n/a" (never "nan")."""
    if value is None or not math.isfinite(value):
        return "n/a"
    return format(value, fmt) + unit


def _since(t: float | None) -> str:
    return "not by the end" if t is None else f"from {t:.2f} s"


def kc_text(kc: dict | None, configured: tuple | None = None) -> str:
    """The workstation's Kc in one line: re-estimated (from what, its residual) or configured (``kc``, as
    ``study.kc.KcChoice.to_dict()`` gives it; None for a run that did not say: ``configured``, the recorded
    config's ``camera.K_c``)."""
    K = kc["K_c"] if kc else configured
    values = f"f = {K[0][0]:.2f}, alpha f = {K[1][1]:.2f}, cx = {K[0][2]:.2f}, cy = {K[1][2]:.2f} px" if K else ""
    if kc and kc["source"] == "reestimated":
        return (f"K_c: re-estimated (Eq. 2-15) from {kc['calibration']}: {values}; residual "
                f"{kc['residual_px']:.3f} px RMS over {kc['points']} points")
    note = kc.get("note", "") if kc else "the run did not re-estimate it (camera.K_c as recorded)"
    return f"K_c: configured ({values})" + (f"; {note}" if note else "")


def report_text(analysis: RunAnalysis) -> str:
    """The run's report for people: what it did, what it did not, and its verdict."""
    s = analysis.summary()
    rms, thesis = s["rms_m"], s["thesis_rms_m"]
    frames, d = s["frames"], s["degraded_frames"]
    lines = [
        f"{s['experiment']} ({s['mode']}, seed {s['seed']}, estimator {s['estimator']}): {frames['tracked']} of "
        f"{frames['received']} frames tracked, {s['velocity_messages']['received']} velocities received",
        f"{'':16s}{'x':>9s}{'y':>9s}{'z':>9s}",
        f"{'RMS t>={:.0f}s (m)'.format(s['settle_s']):16s}" + "".join(f"{_num(rms[k], '.4f'):>9s}" for k in "xyz"),
    ]
    if thesis:
        lines.append(f"{'thesis (m)':16s}" + "".join(f"{thesis[k]:9.4f}" for k in "xyz"))
    lines.append(kc_text(s["kc"], analysis.config_kc))
    skipped = s["convergence_frames_skipped"]
    lines.append(f"|e| from {_num(s['initial_error_m'], '.3f', ' m')} to {_num(s['final_error_m'], '.4f', ' m')}; "
                 f"below 5 cm {_since(s['time_to_5cm_s'])}, below 2 cm {_since(s['time_to_2cm_s'])}"
                 + (f" (over the frames with an estimate; {skipped} without one skipped)" if skipped else ""))
    lines.append(f"tracking error {_num(s['tracking_rms_px'], '.3f', ' px')} RMS; sent velocity error "
                 f"{_num(s['velocity_rms_mps'] * 1e3, '.2f', ' mm/s')} RMS")
    counts = [f"{v} {k.replace('_', ' ')}" for k, v in d.items() if v]
    counts += [f"{v} serial {k.replace('_', ' ')}" for k, v in s["serial"].items() if v]
    if counts:
        lines.append("degraded frames and link faults: " + ", ".join(counts))
    for name, loop in sorted(s["loops"].items()):
        if loop.get("missed"):
            lines.append(f"{name} loop: missed {loop['missed']} of {loop.get('periods', loop.get('ticks', 0))} "
                         f"{loop.get('unit', 'periods')}")
    if s["cpu"].get("per_process"):
        per = s["cpu"]["per_process"]
        lines.append(f"CPU (cores, over the measured run): total {s['cpu']['total']:.2f}; " + ", ".join(
            f"{name} {per[name]:.2f}" for name in sorted(per, key=per.get, reverse=True)))
    lat = s["latency_us"]
    if lat and s["mode"] == "realtime":
        lines.append("latency (us, p50 / p99): " + ", ".join(
            f"{name} {lat[name]['p50']:.0f} / {lat[name]['p99']:.0f}"
            for name in ("frame", "track", "publish", "end_to_end")) + " (frame: exposure mid-time to received)")
    if analysis.prediction is not None:
        lines.append(analysis.prediction.text())
    elif analysis.prediction_note:
        lines.append(analysis.prediction_note)
    if analysis.truth_source != "state":
        lines.append("error against the emulator's true poses: the robots' 1 kHz state is in their hosts' logs "
                     "(rtp node); for the lab's poses: rtp report RUN.mcap HOST_LOG ...")
    if s["refused"]:
        lines.append("refused, never used: " + "; ".join(
            f"{kind.replace('_', ' ')}: " + ", ".join(f"{who} {n}" for who, n in sorted(per.items()))
            for kind, per in sorted(s["refused"].items())))
    if analysis.truncated:
        lines.append(f"warning: the recording is cut short ({analysis.truncated}); this report covers what it holds")
    lines.append(analysis.verdict.text())
    return "\n".join(lines)
