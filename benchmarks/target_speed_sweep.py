"""How the moving-target error depends on the target's own speed: exp2_set3 (the spiral, D = e1) with its target
slowed by a factor s, each estimator on the same lockstep recording.

With D = e1 the UIO rejects v_px; v_py enters the image's y-channel exactly as camera motion does, so the depth it
carries is biased by about Z v_py / v_cy whatever the gains (Section 3.5: the UUB case). The riccati UIO and the
EKF decouple the camera's slower axis instead (``estimators.decoupled_D``), here y: their bias is about
Z v_px / v_cx. The thesis does not give the target's speed in Set 3; this sweep shows what each estimator reaches
for each speed, and so where the thesis's 68 mm (Table 5-4) sits.
Seed 1 (a tuning seed, apart from the judged seeds 100-104).

    .venv/bin/python benchmarks/target_speed_sweep.py [--scales 1,0.5,0.25,0.1] [--out out/speed_sweep]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

from rt_pipeline.errors import EstimatorUnavailableError
from rt_pipeline.experiment.config import load_config
from rt_pipeline.io.recorder import FRAME_TOPIC, read_recording
from rt_pipeline.launch.lockstep import run_lockstep
from rt_pipeline.study.analysis import analyse
from rt_pipeline.study.kc import resolve_kc
from rt_pipeline.study.replay import run_on_recording

KINDS = ("lmi", "scheduled", "riccati", "ekf")


def slowed(cfg, s: float):
    om = cfg.object_motion
    return dataclasses.replace(cfg, object_motion=dataclasses.replace(
        om, radius_rate_mps=om.radius_rate_mps * s, angular_rate_radps=om.angular_rate_radps * s))


def peak_speed_mps(cfg) -> float:
    om = cfg.object_motion
    r_end = om.radius_m + om.radius_rate_mps * cfg.experiment.duration_s
    return math.hypot(om.radius_rate_mps, max(abs(om.radius_m), abs(r_end)) * om.angular_rate_radps)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--set", default="exp2_set3")
    p.add_argument("--scales", default="1,0.5,0.25,0.1")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default="out/speed_sweep")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = load_config(args.set)
    base, _ = resolve_kc(base)  # camera.K_c_source: Kc re-estimated from a calibration run of exp1_set1
    thesis = base.thesis.rms_m if base.thesis else None
    lines = [f"# {args.set}: RMS at t >= {base.experiment.settle_s:g} s (mm, x / y / z) against the target's speed",
             "", f"Seed {args.seed}, lockstep, Kc re-estimated from exp1_set1 as in the thesis. Thesis (Table 5-4): "
             + (" / ".join(f"{1000 * v:.1f}" for v in thesis) if thesis else "n/a"), "",
             "| speed scale | peak target speed (mm/s) | " + " | ".join(KINDS) + " |",
             "|---|---|" + "---|" * len(KINDS)]
    for s in (float(v) for v in args.scales.split(",")):
        cfg = slowed(base, s)
        path = out / f"{args.set}_x{s:g}.mcap"
        run_lockstep(cfg, seed=args.seed, recording=path)
        rec = read_recording(path, skip=(FRAME_TOPIC,))
        a0 = analyse(rec)
        cells = []
        for kind in KINDS:
            try:
                run = run_on_recording(rec, cfg, kind)
            except EstimatorUnavailableError:
                cells.append("n/a")
                continue
            cells.append(" / ".join(f"{1000 * v:.1f}" for v in run.scored(a0).rms_m))
        lines.append(f"| {s:g} | {1000 * peak_speed_mps(cfg):.1f} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
        path.unlink()
    (out / "speed_sweep.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'speed_sweep.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
