"""Where an estimator's error on one set comes from: how much of it is a bias, the x error's two parts, and what
is left when the tracked pixels or the sent velocities are replaced by the true ones.

One lockstep recording (a tuning seed, apart from the judged seeds 100-104), Kc re-estimated from exp1_set1 as in
`rtp reproduce --estimators`. For each estimator, over t >= settle:

* RMS and mean error per axis (mm): an RMS close to |mean| is a bias, not noise;
* the x error split as X = x1 Z gives it: the depth error seen through x1 (X e_z / Z) and the rest (the measured
  x coordinate's own error); when the two have opposite signs they cancel;
* the same estimator fed the true projection of the target (real camera pose, true intrinsics, normalised through
  the Kc in use) instead of the tracked pixels, and fed the camera's true twist instead of the sent one.

    .venv/bin/python benchmarks/bias_breakdown.py [--set exp2_set1] [--seed 1] [--estimators riccati,ekf]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from rt_pipeline.experiment.config import load_config
from rt_pipeline.io.recorder import FRAME_TOPIC, read_recording
from rt_pipeline.launch.lockstep import run_lockstep
from rt_pipeline.study.analysis import analyse, relative_position
from rt_pipeline.study.kc import resolve_kc
from rt_pipeline.study.replay import run_on_recording
from rt_pipeline.study.reproduce import with_duration


def breakdown(position: np.ndarray, truth: np.ndarray, after: np.ndarray) -> dict:
    e = (position - truth)[after]
    X, Z = truth[after, 0], truth[after, 2]
    depth_part = X * e[:, 2] / Z

    def rms(v: np.ndarray) -> float:
        return float(1000 * np.sqrt(np.mean(v**2)))

    return {"rms_mm": [rms(e[:, i]) for i in range(3)], "mean_mm": [float(1000 * v) for v in e.mean(axis=0)],
            "x_from_depth_mm": rms(depth_part), "x_rest_mm": rms(e[:, 0] - depth_part)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--set", default="exp2_set1")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--estimators", default="riccati,ekf")
    p.add_argument("--duration", type=float, default=None, help="shorten the set (s)")
    p.add_argument("--json", default=None, help="write the numbers here")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="rtp-bias-") as tmp:
        cfg, _ = resolve_kc(with_duration(load_config(args.set), args.duration))  # Kc re-estimated (study.kc)
        path = Path(tmp) / "run.mcap"
        run_lockstep(cfg, seed=args.seed, recording=path)
        rec = read_recording(path, skip=(FRAME_TOPIC,))
    a = analyse(rec)
    tp = rec.topics
    estimates = tp["rtp/observer/estimate"]
    t_ns = np.array([e["sample_time_ns"] for e in estimates], dtype=float)
    pixel = np.array([e["pixel"] for e in estimates], dtype=float)
    if not np.all(np.isfinite(pixel)):
        print(f"{args.set}: a frame was not tracked; this breakdown needs every frame", file=sys.stderr)
        return 1
    exact = relative_position(tp["rtp/puma/truth"], tp["rtp/two_link/truth"], t_ns)
    exact_pixel = ((exact / exact[:, 2:3]) @ np.array(cfg.camera.K_c_true).T)[:, :2]
    received = tp["rtp/workstation/velocity"]
    true_twist = {r["seq"]: r for r in tp["rtp/puma/true_velocity"]}
    if not all(r["seq"] in true_twist for r in received):
        print(f"{args.set}: a received velocity has no true twist with its seq", file=sys.stderr)
        return 1
    true_received = [{**true_twist[r["seq"]], "sample_time_ns": r["sample_time_ns"]} for r in received]
    inputs = {"as run": (None, received), "exact pixels": (exact_pixel, received), "true twist": (None, true_received)}
    after = a.t_s >= cfg.experiment.settle_s
    report: dict = {"set": args.set, "seed": args.seed, "Kc": [list(row) for row in cfg.camera.K_c], "estimators": {}}
    print(f"{args.set}, seed {args.seed}: error at t >= {cfg.experiment.settle_s:g} s against the lab's ground truth "
          "(mm, x / y / z)")
    for kind in args.estimators.split(","):
        report["estimators"][kind] = {}
        for label, (pixels, velocities) in inputs.items():
            b = breakdown(run_on_recording(rec, cfg, kind, pixels, velocities).position, a.truth, after)
            report["estimators"][kind][label] = b
            print(f"{kind:8s} {label:13s} RMS " + " / ".join(f"{v:6.2f}" for v in b["rms_mm"])
                  + "   mean " + " / ".join(f"{v:7.2f}" for v in b["mean_mm"])
                  + f"   x: from depth {b['x_from_depth_mm']:.2f}, rest {b['x_rest_mm']:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
