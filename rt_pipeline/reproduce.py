"""``rtp reproduce``: the thesis's seven experiment sets, several seeds each, beside Tables 5-1 to 5-4.

For every set and seed a full run (lockstep by default: deterministic, all components in one process) is
recorded and analysed; the markdown summary gives, per set and axis, the steady-state RMS (mean and spread over
the seeds) beside the thesis's value, and the times to 5 cm and 2 cm. The Tables 5-1/5-2 experiment is redone as
the thesis did it: Kc is re-estimated by least squares (Eq. 2-15) from exp1_set1's recording (the lab's ground
truth normalised coordinates against the tracked pixels), and Exp. I set 2 and Exp. II set 1 are run with the
calibrated and with the re-estimated Kc.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from rt_pipeline.analysis import analyse, relative_position
from rt_pipeline.config import ExperimentConfig, list_experiments, load_config
from rt_pipeline.core.calibration import calibrate
from rt_pipeline.experiment import make_gains
from rt_pipeline.io.recorder import FRAME_TOPIC, read_recording


def run_one(cfg: ExperimentConfig, gains: str, seed: int, out_dir: Path, mode: str = "lockstep",
            keep: bool = True) -> dict:
    from rt_pipeline.launch import run_lockstep, run_realtime

    # Tables 5-3/5-4 compare gains: the UIO with the designed or the thesis's K and Y, whatever the default
    cfg = dataclasses.replace(cfg, observer=dataclasses.replace(cfg.observer, estimator="uio", gains=gains))
    g = make_gains(cfg, gains=gains, find_max_beta=False)
    path = out_dir / f"{cfg.experiment.id}_{gains}_{mode}_seed{seed}.mcap"
    if mode == "lockstep":
        run_lockstep(cfg, g.matrices, seed=seed, recording=path, gains=g.source)
    else:
        run_realtime(cfg, None, g, seed=seed, recording=path, status=False)
    summary = analyse(read_recording(path, skip=(FRAME_TOPIC,))).summary()
    if not keep:  # a recording is about 80 MB (every frame, lossless): keep only what was asked for
        path.unlink()
        summary["recording"] = None
    return summary


def recovered_kc(recording: Path) -> tuple[np.ndarray, float]:
    """Kc by Eq. 2-15 from a static-point recording: lab truth (normalised) against the tracked pixels."""
    rec = read_recording(recording, skip=(FRAME_TOPIC,))
    estimates = rec.topics["rtp/observer/estimate"]
    t_ns = np.array([e["sample_time_ns"] for e in estimates], dtype=float)
    pixels = np.array([e["pixel"] for e in estimates], dtype=float)
    r = relative_position(rec.topics["rtp/puma/state"], rec.topics["rtp/two_link/state"], t_ns)
    keep = np.all(np.isfinite(pixels), axis=1)
    result = calibrate(r[keep, :2] / r[keep, 2:3], pixels[keep])
    return result.K_c, result.residual_rms_px


def _mean_spread(values: list[float]) -> tuple[float, float]:
    a = np.array(values, dtype=float)
    return float(np.nanmean(a)), float(np.nanstd(a))


def reproduce(sets: list[str] | None = None, seeds: int = 5, gains: tuple[str, ...] = ("design", "thesis"),
              out_dir: Path = Path("out/reproduce"), mode: str = "lockstep", duration_s: float | None = None,
              progress: bool = True, keep_recordings: bool = False) -> str:
    sets = sets or list_experiments()
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = [(name, g, seed) for name in sets for g in gains for seed in range(seeds)]
    results: dict[tuple[str, str], list[dict]] = {}
    with _Progress(progress, len(jobs) + 4) as bar:
        for name, g, seed in jobs:
            cfg = _with_duration(load_config(name), duration_s)
            bar.describe(f"{name} {g} seed {seed}")
            keep = keep_recordings or (name == "exp1_set1" and seed == 0)  # the Kc experiment reads that one
            results.setdefault((name, g), []).append(run_one(cfg, g, seed, out_dir, mode, keep))
            bar.advance()
        kc_rows = _kc_experiment(gains[0], out_dir, mode, duration_s, bar) if "exp1_set1" in sets else []
    return _markdown(sets, gains, seeds, results, kc_rows, mode)


def _with_duration(cfg: ExperimentConfig, duration_s: float | None) -> ExperimentConfig:
    if duration_s is None:
        return cfg
    return dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=duration_s))


def _kc_experiment(gains: str, out_dir: Path, mode: str, duration_s: float | None, bar) -> list[tuple]:
    base = out_dir / f"exp1_set1_{gains}_{mode}_seed0.mcap"
    if not base.exists():
        run_one(_with_duration(load_config("exp1_set1"), duration_s), gains, 0, out_dir, mode)
    K, residual = recovered_kc(base)
    rows = []
    for name in ("exp1_set2", "exp2_set1"):
        cfg = _with_duration(load_config(name), duration_s)
        bar.describe(f"{name}: calibrated vs re-estimated Kc")
        before = run_one(cfg, gains, 0, out_dir / "kc_calibrated", mode, keep=False)
        bar.advance()
        optimised = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, K_c=tuple(map(tuple, K))))
        after = run_one(optimised, gains, 0, out_dir / "kc_reestimated", mode, keep=False)
        bar.advance()
        thesis = cfg.thesis
        rows.append((name, before["rms_m"], after["rms_m"],
                     thesis.rms_without_Kc_optimization_m if thesis else (), thesis.rms_with_Kc_optimization_m
                     if thesis else ()))
    rows.insert(0, ("Kc", K, residual))
    return rows


def _markdown(sets, gains, seeds, results, kc_rows, mode) -> str:
    lines = [f"# Thesis experiments reproduced ({mode}, {seeds} seed{'s' if seeds != 1 else ''} per set)", "",
             "Steady-state RMS position error (m) over t >= settle time, mean +- spread over the seeds, beside the "
             "thesis's Tables 5-3 and 5-4; times (s) after which |e| stays below 5 cm and 2 cm (nan: not by the "
             "end of the run).", ""]
    for g in gains:
        lines += [f"## Gains: {g}", "",
                  "| set | x (m) | thesis x | y (m) | thesis y | z (m) | thesis z | to 5 cm (s) | to 2 cm (s) |"
                  " final / initial abs error (m) | tracking (px) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for name in sets:
            rs = results.get((name, g), [])
            if not rs:
                continue
            cells = [name]
            thesis = rs[0]["thesis_rms_m"]
            for axis in "xyz":
                m, s = _mean_spread([r["rms_m"][axis] for r in rs])
                cells += [f"{m:.4f} +- {s:.4f}", f"{thesis[axis]:.4f}"]
            for key in ("time_to_5cm_s", "time_to_2cm_s"):
                m, _ = _mean_spread([r[key] for r in rs])
                cells.append("nan" if math.isnan(m) else f"{m:.2f}")
            final, initial = (_mean_spread([r[k] for r in rs])[0] for k in ("final_error_m", "initial_error_m"))
            cells.append(f"{final:.3f} / {initial:.3f}")
            cells.append(f"{_mean_spread([r['tracking_rms_px'] for r in rs])[0]:.3f}")
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    if kc_rows:
        (_, K, residual), rows = kc_rows[0], kc_rows[1:]
        lines += ["## Tables 5-1 and 5-2: calibrated Kc against the Kc re-estimated from exp1_set1", "",
                  f"Re-estimated Kc (Eq. 2-15, pixel residual {residual:.3f} px RMS): f = {K[0, 0]:.2f}, "
                  f"alpha f = {K[1, 1]:.2f}, cx = {K[0, 2]:.2f}, cy = {K[1, 2]:.2f}.", "",
                  "| set | axis | calibrated Kc (m) | re-estimated Kc (m) | thesis w/o optimisation | thesis with |",
                  "|---|---|---|---|---|---|"]
        for name, before, after, t_without, t_with in rows:
            for i, axis in enumerate("xyz"):
                tw = f"{t_without[i]:.4f}" if t_without else ""
                tw2 = f"{t_with[i]:.4f}" if t_with else ""
                lines.append(f"| {name} | {axis} | {before[axis]:.4f} | {after[axis]:.4f} | {tw} | {tw2} |")
        lines.append("")
    return "\n".join(lines)


class _Progress:
    def __init__(self, enabled: bool, total: int) -> None:
        self.enabled = enabled
        self.total = total
        self._progress = None
        self._task = None

    def __enter__(self) -> _Progress:
        if self.enabled:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/"
                                      "{task.total}"), TimeElapsedColumn(), transient=False)
            self._progress.start()
            self._task = self._progress.add_task("runs", total=self.total)
        return self

    def describe(self, text: str) -> None:
        if self._progress:
            self._progress.update(self._task, description=text)

    def advance(self) -> None:
        if self._progress:
            self._progress.advance(self._task)

    def __exit__(self, *exc: object) -> None:
        if self._progress:
            self._progress.stop()
