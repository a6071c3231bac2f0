"""Benchmarks of the vision path: render one camera frame, track the marker in one frame.

    .venv/bin/python benchmarks/bench_vision.py [--repeat N] [--json PATH] [--accuracy]

Render: the default sensor model (8 ms exposure with motion blur from camera and marker motion, shot and read
noise, 8-bit quantisation), a camera moving like Experiment I set 1 and a target moving like Experiment II.
Track: one `MarkerTracker.update` on consecutive rendered frames (KLT forward and backward, re-anchoring,
appearance check); the first frame's acquisition (full-frame search) is timed separately.
Goals (vision brief): render < 4 ms, track < 2 ms, median. This is a shared 2-core machine: read medians.

``--accuracy`` also renders and tracks all seven thesis sets (270 frames each) with the default and with a
noise-free, blur-free sensor, prints the tracking RMS per set, and runs the Kc calibration of Section 5.1 on
Experiment I set 1.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from pathlib import Path

import numpy as np

from hw_emulators.scene.renderer import MarkerPose, SceneRenderer, SensorModel, pose_matrix
from rt_pipeline.core.model.synthetic import DOWNWARD
from rt_pipeline.core.vision.calibration_data import calibrate_from_run
from rt_pipeline.core.vision.tracker import MarkerTracker, TrackerConfig, TrackQuality
from rt_pipeline.experiment.config import list_experiments, load_config
from rt_pipeline.launch.closed_form import make_camera, make_point

FRAME_RATE_HZ = 30.0
T0_S = 0.01


def _stats(samples_s: list[float]) -> dict:
    ms = sorted(s * 1e3 for s in samples_s)
    return {"median_ms": statistics.median(ms), "p90_ms": ms[int(0.9 * (len(ms) - 1))], "n": len(ms)}


def _scene():
    """Experiment I set 1's camera motion (v_c = (0.01, 0.05, 0) m/s, omega = (0, 0, -0.05) rad/s, 0.8 m up) in
    closed form with plain floats, as a device would interpolate its pose stream; a target carried under it."""
    cfg = load_config("exp1_set1")
    vx, vy, wz = 0.010, 0.050, -0.05

    def pose(t: float) -> np.ndarray:
        th = wz * t
        c, s = math.cos(th), math.sin(th)
        jx = (s * vx - (1.0 - c) * vy) / wz  # integral of Rz(wz t) v, mapped by DOWNWARD (y, z flip)
        jy = ((1.0 - c) * vx + s * vy) / wz
        T = np.eye(4)
        T[:3, :3] = DOWNWARD @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        T[:3, 3] = (jx, -jy, 0.8)
        return T

    def marker(t: float) -> MarkerPose:  # back and forth under the camera at up to 0.07 m/s
        T = pose(t)
        return MarkerPose((T[0, 3] + 0.1 * math.sin(2 * math.pi * t / 9.0), T[1, 3] - 0.03, 0.0), 0.3 * t)

    return cfg, pose, marker


def bench_render(repeat: int) -> dict:
    cfg, pose, marker = _scene()
    renderer = SceneRenderer(cfg.camera.K_c_true, sensor=SensorModel())
    for k in range(100):  # warm-up (the first frames after building the texture run slower)
        renderer.render(round((T0_S + k / FRAME_RATE_HZ) * 1e9), pose, marker, seq=k)
    samples = []
    for k in range(repeat):
        t_ns = round((T0_S + k / FRAME_RATE_HZ) * 1e9)
        t0 = time.perf_counter()
        renderer.render(t_ns, pose, marker, seq=k)
        samples.append(time.perf_counter() - t0)
    ideal = SceneRenderer(cfg.camera.K_c_true, sensor=SensorModel(noise=False, motion_blur=False))
    samples_ideal = []
    for k in range(repeat):
        t_s = T0_S + k / FRAME_RATE_HZ
        t0 = time.perf_counter()
        ideal.render(round(t_s * 1e9), pose(t_s), marker(t_s), seq=k)
        samples_ideal.append(time.perf_counter() - t0)
    return {"render (default sensor, blur)": _stats(samples), "render (no noise, no blur)": _stats(samples_ideal)}


def bench_track(repeat: int) -> dict:
    cfg, pose, marker = _scene()
    renderer = SceneRenderer(cfg.camera.K_c_true, sensor=SensorModel())
    frames = [renderer.render(round((T0_S + k / FRAME_RATE_HZ) * 1e9), pose, marker, seq=k) for k in range(repeat)]
    tracker = MarkerTracker(TrackerConfig(), K_c=cfg.camera.K_c)
    samples, acquire = [], []
    for _ in range(3):
        tracker.reset()
        t0 = time.perf_counter()
        first = tracker.update(frames[0].image, frames[0].t_exposure_mid_ns)
        acquire.append(time.perf_counter() - t0)
        assert first.quality == TrackQuality.ACQUIRED, first
    for f in frames[1:]:
        t0 = time.perf_counter()
        res = tracker.update(f.image, f.t_exposure_mid_ns)
        samples.append(time.perf_counter() - t0)
        assert res.quality == TrackQuality.TRACKED, res
    return {"track (KLT + re-anchor + appearance)": _stats(samples), "acquire (full-frame search)": _stats(acquire)}


# -- accuracy over the thesis sets ------------------------------------------------------------------------
def run_set(name: str, sensor: SensorModel, **tracker_options) -> dict:
    cfg = load_config(name)
    camera = make_camera(cfg)
    point = make_point(cfg, camera)
    renderer = SceneRenderer(cfg.camera.K_c_true, sensor=sensor)
    tracker = MarkerTracker(TrackerConfig(**tracker_options), K_c=cfg.camera.K_c)

    def pose(t: float) -> np.ndarray:
        R, c = camera.pose(t)
        return pose_matrix(R, c)

    def marker(t: float) -> MarkerPose:
        return MarkerPose(tuple(point.position(t, camera)))

    n = round(cfg.experiment.duration_s * FRAME_RATE_HZ)
    err, m, px, q = [], [], [], []
    for k in range(n):
        t = T0_S + k / FRAME_RATE_HZ
        frame = renderer.render(round(t * 1e9), pose, marker, seq=k)
        res = tracker.update(frame.image, frame.t_exposure_mid_ns)
        T = pose(t)
        r = T[:3, :3].T @ (np.asarray(marker(t).position_m) - T[:3, 3])
        m.append(r[:2] / r[2])
        px.append(res.pixel)
        q.append(int(res.quality))
        if res.ok:
            err.append(np.subtract(res.pixel, renderer.marker_pixel(T, marker(t))))
    e = np.array(err)
    return {"rms_px": float(np.sqrt(np.mean(np.sum(e**2, axis=1)))), "max_px": float(np.max(np.hypot(*e.T))),
            "mean_px": e.mean(axis=0).tolist(), "tracked": tracker.tracked, "acquired": tracker.acquired,
            "lost": tracker.lost, "frames": n, "m": np.array(m), "pixels": np.array(px), "quality": np.array(q)}


def bench_accuracy() -> dict:
    rows = {}
    variants = {
        "default": (SensorModel(), {}),
        "noise/blur off": (SensorModel(noise=False, motion_blur=False), {}),
        "default, cornerSubPix only": (SensorModel(), {"refinement": "corner"}),
    }
    print(f"{'set':10s} " + " ".join(f"{v:>30s}" for v in variants) + "   (RMS / max px, frames lost)")
    calib = None
    for name in list_experiments():
        row = {}
        for label, (sensor, opts) in variants.items():
            res = run_set(name, sensor, **opts)
            if name == "exp1_set1" and label == "default":
                result, corr = calibrate_from_run(res["m"], res["pixels"], res["quality"])
                calib = {"K_c": result.K_c.tolist(), "theta": result.theta.tolist(),
                         "K_c_true": load_config(name).camera.K_c_true, "n": corr.n,
                         "residual_rms_px": result.residual_rms_px}
            row[label] = {k: v for k, v in res.items() if k not in ("m", "pixels", "quality")}
        rows[name] = row
        print(f"{name:10s} " + " ".join(f"{r['rms_px']:>13.4f} / {r['max_px']:.4f} ({r['lost']:2d})"
                                        for r in row.values()))
    if calib is not None:
        th, Kt = calib["theta"], np.array(calib["K_c_true"])
        print(f"Kc from exp1_set1 (Eq. 2-15, {calib['n']} TRACKED frames): f = {th[0]:.3f} (true {Kt[0, 0]}), "
              f"alpha f = {th[1]:.3f} ({Kt[1, 1]}), cx = {th[2]:.3f} ({Kt[0, 2]}), cy = {th[3]:.3f} ({Kt[1, 2]}); "
              f"residual {calib['residual_rms_px']:.4f} px")
    return {"sets": rows, "calibration": calib}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=300)
    parser.add_argument("--json", help="write the numbers to this file")
    parser.add_argument("--accuracy", action="store_true", help="also track all seven thesis sets (about 1 min)")
    args = parser.parse_args(argv)
    out = {}
    out.update(bench_render(args.repeat))
    out.update(bench_track(args.repeat))
    goals = {"render (default sensor, blur)": 4.0, "track (KLT + re-anchor + appearance)": 2.0}
    for name, s in out.items():
        goal = goals.get(name)
        verdict = "" if goal is None else (f"  goal < {goal} ms: " + ("met" if s["median_ms"] < goal else "MISSED"))
        print(f"{name:40s} median {s['median_ms']:7.3f} ms   p90 {s['p90_ms']:7.3f} ms   (n = {s['n']}){verdict}")
    if args.accuracy:
        out["accuracy"] = bench_accuracy()
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
