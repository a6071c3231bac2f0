"""``rtp reproduce``: the thesis's seven experiment sets, several seeds each, beside Tables 5-1 to 5-4.

For every set and seed (0, 1, ...) one full run (lockstep by default: deterministic, all components in one
process) is recorded and analysed with every estimator (by default the project's default estimator, ``lmi`` and
``thesis``: the UIO with the designed and with the printed gains): the run's workstation runs the first, the
others run on its measurements (``run_one``), which gives each the analysis of a run of its own. The markdown
summary starts with its headline, the default estimator's RMS against the thesis's per set and axis, then gives
per estimator, set and axis the steady-state RMS in mm (mean, and spread over the seeds when there is more than
one) beside the thesis's value, and the times to 5 cm and 2 cm. Every run uses the Kc of its
``camera.K_c_source`` (by default re-estimated by Eq. 2-15 from a calibration run of exp1_set1, ``study.kc``,
as the thesis did before its Tables 5-3 and 5-4); the Tables 5-1/5-2 experiment runs Exp. I set 2 and Exp. II
set 1 with the configured (calibrated) Kc and with the re-estimated one.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
import rich.progress

from rt_pipeline.errors import DesignError, EstimatorUnavailableError
from rt_pipeline.experiment.config import ExperimentConfig, list_experiments, load_config
from rt_pipeline.io.recorder import FRAME_TOPIC, Recording, read_recording
from rt_pipeline.launch.lockstep import run_lockstep
from rt_pipeline.launch.realtime import run_realtime
from rt_pipeline.study.analysis import analyse
from rt_pipeline.study.kc import resolve_kc
from rt_pipeline.study.replay import with_estimator

#: the sets of Tables 5-1 and 5-2
KC_SETS = ("exp1_set2", "exp2_set1")


def run_one(cfg: ExperimentConfig, estimators: tuple[str, ...], seed: int, out_dir: Path, mode: str = "lockstep",
            keep: bool = True) -> list[dict]:
    """One recorded run of the set and seed with the Kc of its ``camera.K_c_source`` (``study.kc``), and every
    estimator of ``estimators`` on its measurements; their analyses' summaries in that order, ``{"unavailable":
    why}`` for an estimator that cannot be built for the set (a design that is infeasible there).

    The run's workstation runs the first estimator that can be built; every other one runs on the frames'
    tracks and the velocity samples the workstation had (``replay.with_estimator``). The estimator takes no
    part in what is measured, so each summary is the one a run of its own with that estimator gives (in
    lockstep exactly: ``tests/study/test_reproduce.py``), and a set costs one run, not one per estimator."""
    summaries: dict[str, dict] = {}
    rec = None
    for estimator in estimators:  # the run, with the first estimator that can be built
        run_cfg, kc = resolve_kc(_with_estimator(cfg, estimator))
        path = out_dir / f"{run_cfg.experiment.id}_{estimator}_{mode}_seed{seed}.mcap"
        try:
            if mode == "lockstep":  # analysed from memory; a file (about 80 MB, every frame) only when it is kept
                rec = run_lockstep(run_cfg, seed=seed, recording=path if keep else None, notices=False,
                                   kc=kc.to_dict(), in_memory=True).recording
            else:
                run_realtime(run_cfg, seed=seed, recording=path, status=False, kc=kc.to_dict())
                rec = read_recording(path, skip=(FRAME_TOPIC,))
                if not keep:
                    path.unlink(missing_ok=True)
        except (EstimatorUnavailableError, DesignError) as exc:  # this estimator for this set: said in its row
            summaries[estimator] = {"unavailable": str(exc)}
            continue
        summaries[estimator] = _summary(rec, keep)
        break
    for estimator in estimators:
        if estimator in summaries or rec is None:
            continue
        try:
            summaries[estimator] = _summary(with_estimator(rec, _with_estimator(run_cfg, estimator), estimator), keep)
        except (EstimatorUnavailableError, DesignError) as exc:
            summaries[estimator] = {"unavailable": str(exc)}
    return [summaries[e] for e in estimators]


def _with_estimator(cfg: ExperimentConfig, estimator: str) -> ExperimentConfig:
    return dataclasses.replace(cfg, observer=dataclasses.replace(cfg.observer, estimator=estimator))


def _summary(rec: Recording, keep: bool) -> dict:
    """The analysis's summary, its recording named only when the file is kept."""
    summary = analyse(rec).summary()
    if not keep:
        summary["recording"] = None
    return summary


def _mean_spread(values: list[float]) -> tuple[float, float]:
    """Mean and standard deviation of the finite values (NaN, NaN when there is none: no warning)."""
    a = np.array(values, dtype=float)
    a = a[np.isfinite(a)]
    return (float(a.mean()), float(a.std())) if a.size else (math.nan, math.nan)


def _mm(values_m: list[float], seeds: int) -> str:
    """A cell in mm: the mean, with its spread over the seeds only when there is more than one."""
    m, s = _mean_spread(values_m)
    if not math.isfinite(m):
        return "n/a"
    return f"{1e3 * m:.2f} ± {1e3 * s:.2f}" if seeds > 1 else f"{1e3 * m:.2f}"


def default_estimator() -> str:
    """The estimator the project's configs run (``observer.estimator`` of the default set): the headline's."""
    return load_config().observer.estimator


def reproduce(sets: list[str] | None = None, seeds: int = 5, estimators: tuple[str, ...] | None = None,
              out_dir: Path = Path("out/reproduce"), mode: str = "lockstep", duration_s: float | None = None,
              progress: bool = True, keep_recordings: bool = False, jobs: int | None = None) -> str:
    """Every set with every estimator over seeds 0 .. ``seeds`` - 1, and the Kc experiment; the markdown summary.
    ``estimators`` default to the project's default estimator, ``lmi`` and ``thesis``; the default estimator is
    always run (the summary's headline). Lockstep runs go on ``jobs`` processes at once (default: one per core;
    each run is deterministic, so the summary does not depend on it); real-time runs one at a time."""
    sets = sets or list_experiments()
    headline = default_estimator()
    estimators = tuple(dict.fromkeys((headline, *(estimators or ("lmi", "thesis")))))
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = [(with_duration(load_config(name), duration_s), estimators, seed, out_dir, mode, keep_recordings)
            for name in sets for seed in range(seeds)]
    kc_runs = _kc_runs(estimators[0], out_dir, mode, duration_s) if "exp1_set1" in sets else []
    for cfg, *_ in runs + kc_runs:  # one calibration run per camera, here: the workers find it cached
        resolve_kc(cfg)
    workers = 1 if mode != "lockstep" else max(1, min(jobs or os.cpu_count() or 1, len(runs) + len(kc_runs)))
    with Progress(progress, len(runs) + len(kc_runs)) as bar:
        summaries = _run_all(runs + kc_runs, workers, bar)
    results: dict[tuple[str, str], list[dict]] = {}
    for (cfg, ests, *_), per_estimator in zip(runs, summaries, strict=False):
        for est, summary in zip(ests, per_estimator, strict=True):
            results.setdefault((cfg.experiment.id, est), []).append(summary)
    kc_rows = _kc_rows(kc_runs, [s[0] for s in summaries[len(runs):]]) if kc_runs else []
    return _markdown(sets, estimators, seeds, results, kc_rows, mode, headline)


def _run_all(runs: list[tuple], workers: int, bar: Progress) -> list[list[dict]]:
    """``run_one(*run)`` for every run, in this process (``workers`` 1) or on that many processes; each run's
    summaries (one per estimator) in the order of ``runs``."""
    label = [f"{cfg.experiment.id} seed {seed}" for cfg, _, seed, *_ in runs]
    if workers == 1:
        out = []
        for run, text in zip(runs, label, strict=True):
            bar.describe(text)
            out.append(run_one(*run))
            bar.advance()
        return out
    summaries: list[list[dict] | None] = [None] * len(runs)
    # spawn: a fresh interpreter per worker, nothing of this process's threads (the progress bar's) inherited
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        pending = {pool.submit(run_one, *run): i for i, run in enumerate(runs)}
        bar.describe(f"{workers} runs at a time")
        for future in as_completed(pending):
            i = pending[future]
            summaries[i] = future.result()
            bar.describe(f"{workers} runs at a time; done: {label[i]}")
            bar.advance()
    return summaries


def with_duration(cfg: ExperimentConfig, duration_s: float | None) -> ExperimentConfig:
    if duration_s is None:
        return cfg
    return dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=duration_s))


def _kc_runs(estimator: str, out_dir: Path, mode: str, duration_s: float | None) -> list[tuple]:
    """Tables 5-1 and 5-2: Exp. I set 2 and Exp. II set 1 with the configured Kc and with the re-estimated one
    (``run_one`` arguments, in that order per set)."""
    runs = []
    for name in KC_SETS:
        cfg = with_duration(load_config(name), duration_s)
        for source, folder in (("configured", "kc_calibrated"), ("reestimated", "kc_reestimated")):
            camera = dataclasses.replace(cfg.camera, K_c_source=source)
            runs.append((dataclasses.replace(cfg, camera=camera), (estimator,), 0, out_dir / folder, mode, False))
    return runs


def _kc_rows(runs: list[tuple], summaries: list[dict]) -> list[tuple]:
    """The Kc experiment's rows: ("Kc", K, residual), then per set (name, before, after, thesis without, with)."""
    _, choice = resolve_kc(runs[1][0])
    rows: list[tuple] = [("Kc", np.array(choice.K_c), choice.residual_px)]
    for k in range(0, len(runs), 2):
        cfg = runs[k][0]
        thesis = cfg.thesis
        rows.append((cfg.experiment.id, summaries[k]["rms_m"], summaries[k + 1]["rms_m"],
                     thesis.rms_without_Kc_optimization_m if thesis else (),
                     thesis.rms_with_Kc_optimization_m if thesis else ()))
    return rows


def _markdown(sets, estimators, seeds, results, kc_rows, mode, headline) -> str:
    seed_text = "seed 0" if seeds == 1 else f"seeds 0 to {seeds - 1}"
    spread = "mean ± standard deviation over the seeds" if seeds > 1 else "one seed, so no spread"
    lines = [f"# Thesis experiments reproduced ({mode}, {seed_text} per set: the runs' --seed)", "",
             f"Steady-state RMS position error in mm over t >= the set's settle time ({spread}), beside the "
             "thesis's Tables 5-3 and 5-4; times (s) after which |e| stays below 5 cm and 2 cm (-: not by the "
             "end of the run).", ""]
    lines += _headline(sets, headline, seeds, results)
    for est in estimators:
        lines += [f"## Estimator: {est}" + (" (the default)" if est == headline else ""), "",
                  "| set | x (mm) | thesis x | y (mm) | thesis y | z (mm) | thesis z | to 5 cm (s) | to 2 cm (s) |"
                  " final / initial abs error (mm) | tracking (px) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for name in sets:
            rs = results.get((name, est), [])
            if not rs:
                continue
            if "unavailable" in rs[0]:
                lines.append(f"| {name} | not available: {rs[0]['unavailable']} |" + " |" * 9)
                continue
            cells = [name]
            thesis = rs[0]["thesis_rms_m"]
            for axis in "xyz":
                cells += [_mm([r["rms_m"][axis] for r in rs], seeds), f"{1e3 * thesis[axis]:.2f}"]
            for key in ("time_to_5cm_s", "time_to_2cm_s"):
                reached = [r[key] for r in rs if r[key] is not None]
                cells.append(f"{np.mean(reached):.2f}" if len(reached) == len(rs) else
                             f"{np.mean(reached):.2f} ({len(reached)} of {len(rs)} seeds)" if reached else "-")
            final, initial = (_mean_spread([r[k] for r in rs])[0] for k in ("final_error_m", "initial_error_m"))
            cells.append(f"{1e3 * final:.1f} / {1e3 * initial:.1f}")
            cells.append(f"{_mean_spread([r['tracking_rms_px'] for r in rs])[0]:.3f}")
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    if kc_rows:
        (_, K, residual), rows = kc_rows[0], kc_rows[1:]
        lines += [f"## Tables 5-1 and 5-2: calibrated Kc against the Kc re-estimated from exp1_set1 ({estimators[0]}, "
                  "seed 0)", "",
                  f"Re-estimated Kc (Eq. 2-15, pixel residual {residual:.3f} px RMS): f = {K[0, 0]:.2f}, "
                  f"alpha f = {K[1, 1]:.2f}, cx = {K[0, 2]:.2f}, cy = {K[1, 2]:.2f}.", "",
                  "| set | axis | calibrated Kc (mm) | re-estimated Kc (mm) | thesis w/o optimisation (mm) | "
                  "thesis with (mm) |",
                  "|---|---|---|---|---|---|"]
        for name, before, after, t_without, t_with in rows:
            for i, axis in enumerate("xyz"):
                tw = f"{1e3 * t_without[i]:.2f}" if t_without else ""
                tw2 = f"{1e3 * t_with[i]:.2f}" if t_with else ""
                lines.append(f"| {name} | {axis} | {1e3 * before[axis]:.2f} | {1e3 * after[axis]:.2f} | {tw} | "
                             f"{tw2} |")
        lines.append("")
    return "\n".join(lines)


def _headline(sets, headline: str, seeds: int, results) -> list[str]:
    """The answer first: the default estimator's RMS against the thesis's, per set and axis, and how many of
    them are at or below it."""
    rows, at_or_below, judged = [], 0, 0
    for name in sets:
        rs = results.get((name, headline), [])
        if not rs or "unavailable" in rs[0]:
            continue
        cells = [name]
        for axis in "xyz":
            ours = _mean_spread([r["rms_m"][axis] for r in rs])[0]
            thesis = rs[0]["thesis_rms_m"][axis]
            ok = math.isfinite(ours) and ours <= thesis
            at_or_below += ok
            judged += 1
            cells.append(f"{_mm([r['rms_m'][axis] for r in rs], seeds)} vs {1e3 * thesis:.2f}"
                         + ("" if ok else " (above)"))
        rows.append("| " + " | ".join(cells) + " |")
    return [f"## Headline: {headline} (the project's default estimator) against the thesis", "",
            f"{at_or_below} of {judged} set-axis RMS values at or below the thesis's (ours vs thesis, mm).", "",
            "| set | x | y | z |", "|---|---|---|---|", *rows, ""]


class Progress:
    """A rich progress bar over ``total`` steps (nothing when not ``enabled``)."""

    def __init__(self, enabled: bool, total: int) -> None:
        self.enabled = enabled
        self.total = total
        self._progress = None
        self._task = None

    def __enter__(self) -> Progress:
        if self.enabled:
            bar = rich.progress
            self._progress = bar.Progress(bar.TextColumn("{task.description}"), bar.BarColumn(),
                                          bar.TextColumn("{task.completed}/{task.total}"), bar.TimeElapsedColumn(),
                                          transient=False)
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
