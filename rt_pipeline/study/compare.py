"""The estimator comparison (``rtp compare``): every estimator on the same lockstep recordings, beside the thesis.

For each set and judged seed one lockstep run is recorded (the configured estimator in the loop), then each
estimator runs on that recording's measurements (``replay.run_on_recording``), so that they differ in nothing
but the estimator. By default every set uses the Kc re-estimated by Eq. 2-15 from a calibration run of
exp1_set1, as the thesis did before its Tables 5-3 and 5-4. The markdown gives a table per set (RMS per axis,
times to 5 cm and 2 cm, compute per frame), a figure per set, and the goals judged for the default estimator.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from rt_pipeline.errors import DesignError, EstimatorUnavailableError
from rt_pipeline.experiment.config import list_experiments, load_config
from rt_pipeline.experiment.estimators import decoupled_D
from rt_pipeline.io.recorder import FRAME_TOPIC, read_recording
from rt_pipeline.launch.lockstep import run_lockstep
from rt_pipeline.study.analysis import analyse
from rt_pipeline.study.figures import plot_estimators
from rt_pipeline.study.kc import resolve_kc
from rt_pipeline.study.replay import run_on_recording
from rt_pipeline.study.reproduce import Progress, with_duration

#: the judged seeds start here; nothing was tuned on emulated runs (the designs use the model and the sensor
#: model only), and any future tuning must use seeds below this
JUDGED_SEED0 = 100
KC_CHOICES = ("reestimated", "calibrated")


def compare(sets: list[str], seeds: int, names: tuple[str, ...], out_dir, duration_s: float | None = None,
            progress: bool = True, kc: str = "reestimated") -> str:
    """Lockstep runs of each set (the configured estimator in the loop, every stream recorded), then each
    estimator of ``names`` on each recording's measurements; a markdown table per set and axis beside the thesis,
    and a figure per set. An estimator that cannot be built for a set says why in its row.

    ``kc``: the Kc the workstation and every estimator use: ``reestimated`` (the thesis's procedure, as its
    Tables 5-3/5-4 were made: ``study.kc``) or ``calibrated`` (the configured one)."""
    if kc not in KC_CHOICES:
        raise ValueError(f"kc must be one of {KC_CHOICES}, got {kc!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    kc_note = "Kc: the configured (calibrated) one."
    rows: dict[tuple[str, str], list[dict]] = {}
    curves: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    notes: dict[tuple[str, str], str] = {}
    with Progress(progress, len(sets) * seeds) as bar:
        for name in sets:
            cfg = with_duration(load_config(name), duration_s)
            source = "reestimated" if kc == "reestimated" else "configured"
            cfg, choice = resolve_kc(dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera,
                                                                                         K_c_source=source)))
            if choice.source == "reestimated":
                kc_note = f"{choice.text()}; used for every set as in the thesis."
            if decoupled_D(cfg) != cfg.observer.D and {"riccati", "ekf"} & set(names):
                axis = "x" if decoupled_D(cfg)[0][0] else "y"
                notes[(name, "decoupling")] = (
                    f"riccati and ekf: the unknown input along image {axis} (observer.uub_decoupling = slower_axis: "
                    f"the camera's slower axis in this UUB set), the other estimators along D = "
                    f"{[row[0] for row in cfg.observer.D]}")
            for k in range(seeds):
                seed = JUDGED_SEED0 + k
                bar.describe(f"{name} seed {seed}")
                path = out_dir / f"{name}_seed{seed}.mcap"
                run_lockstep(cfg, seed=seed, recording=path, notices=False, kc=choice.to_dict())
                rec = read_recording(path, skip=(FRAME_TOPIC,))  # the estimators take the tracked pixels
                base = analyse(rec)
                for est in names:
                    try:
                        run = run_on_recording(rec, cfg, est)
                    except (EstimatorUnavailableError, DesignError) as exc:
                        notes[(name, est)] = str(exc)
                        continue
                    a = run.scored(base)
                    rows.setdefault((name, est), []).append(
                        {"rms": a.rms_m, "t5": _seconds(a.time_to(0.05)), "t2": _seconds(a.time_to(0.02)),
                         "us": run.update_us})
                    if k == 0:
                        curves.setdefault(name, {})[est] = (a.t_s, np.linalg.norm(a.error, axis=1))
                path.unlink()
                bar.advance()
    figures = {name: plot_estimators(name, c, out_dir / f"{name}_estimators.png", JUDGED_SEED0)
               for name, c in curves.items()}
    return _markdown(sets, names, seeds, rows, notes, figures, kc_note)


def _seconds(t: float | None) -> float:
    """A time to converge as a float for averaging (NaN: not by the end)."""
    return math.nan if t is None else t


def _time_cell(t: float) -> str:
    return "-" if not math.isfinite(t) else f"{t:.2f}"


def _markdown(sets, names, seeds, rows, notes, figures, kc_note: str = "") -> str:
    lines = [f"# Estimators on identical recordings ({seeds} judged seeds from {JUDGED_SEED0}, lockstep)", "",
             "RMS over t >= settle (mm, mean +- spread over seeds); times to 5 cm and 2 cm (s, mean; -: not "
             "reached); median compute per frame (us).", "", kc_note, "",
             "Guarantees: thesis and lmi, the design's certified decay rate at the set's nominal velocities (the "
             "thesis's A is not the plant's linearisation, see docs/ARCHITECTURE.md); scheduled: one common "
             "Lyapunov matrix over the velocity box (quadratic stability for any variation inside it); riccati: "
             "along the measured velocities, the Kalman-Bucy filter's for its linearisation at the "
             "estimate (local, as the EKF's); ekf: none.", ""]
    for name in sets:
        thesis = load_config(name).thesis
        lines += [f"## {name}", "", "| estimator | x | y | z | to 5 cm | to 2 cm | us/frame |",
                  "|---|---|---|---|---|---|---|"]
        if thesis is not None:
            t = [f"{1000 * v:.1f}" for v in thesis.rms_m]
            lines.append(f"| thesis (Tables 5-3/5-4) | {t[0]} | {t[1]} | {t[2]} | ~2 | | |")
        for est in names:
            rs = rows.get((name, est))
            if not rs:
                lines.append(f"| {est} | {notes.get((name, est), 'not run')} | | | | | |")
                continue
            rms = np.array([r["rms"] for r in rs], dtype=float) * 1000
            cells = [f"{np.nanmean(rms[:, i]):.2f} +- {np.nanstd(rms[:, i]):.2f}" for i in range(3)]
            t5 = np.nanmean([r["t5"] for r in rs]) if any(np.isfinite(r["t5"]) for r in rs) else float("nan")
            t2 = np.nanmean([r["t2"] for r in rs]) if any(np.isfinite(r["t2"]) for r in rs) else float("nan")
            us = np.nanmedian([r["us"] for r in rs])
            lines.append(f"| {est} | {cells[0]} | {cells[1]} | {cells[2]} | {_time_cell(t5)} | {_time_cell(t2)} "
                         f"| {us:.0f} |")
        for note in ("decoupling",):
            if (name, note) in notes:
                lines += ["", notes[(name, note)]]
        if name in figures:
            lines += ["", f"![{name}]({figures[name].name})"]
        lines.append("")
    return "\n".join(lines + goal_summary(sets, rows))


#: Tables 5-3 and 5-4's averages as printed (m; Table 5-3's z is printed 0.0221, its four sets average 0.0321)
THESIS_AVERAGES_M = {"exp1": (0.0046, 0.0145, 0.0221), "exp2": (0.0174, 0.0136, 0.0621)}
#: the study's goals: at most the thesis's RMS, within this factor of the EKF's, 5 cm within this time
EKF_RATIO_GOAL, T5_GOAL_S = 1.5, 2.0


def goal_summary(sets: list[str], rows: dict[tuple[str, str], list[dict]]) -> list[str]:
    """Markdown lines judging the default estimator (``observer.estimator`` of the sets) on the study's goals:
    the thesis's RMS per set and axis, the thesis's averages per experiment (sets missing from the study count
    as missing), the EKF's RMS within ``EKF_RATIO_GOAL`` and 5 cm within ``T5_GOAL_S``. Empty without it or the
    EKF in the study."""
    if not sets:
        return []
    best = load_config(sets[0]).observer.estimator
    if not any((name, best) in rows for name in sets) or not any((name, "ekf") in rows for name in sets):
        return []

    def mean_rms(name: str, est: str) -> np.ndarray | None:
        rs = rows.get((name, est))
        return np.nanmean(np.array([r["rms"] for r in rs], dtype=float), axis=0) if rs else None

    def position_rms(name: str, est: str) -> float:
        """The RMS of |e| (all axes together: the root of the per-axis mean squares), mean over seeds."""
        rs = rows.get((name, est))
        return float(np.nanmean(np.linalg.norm(np.array([r["rms"] for r in rs], dtype=float), axis=1))) if rs \
            else math.nan

    lines = [f"## Goals: {best} (the default) against the thesis and the EKF", "",
             f"| set | at most the thesis's RMS (x / y / z) | {best} / ekf RMS (x / y / z) | {best} / ekf RMS of "
             f"abs(e) | to 5 cm, {best} / ekf (s) |", "|---|---|---|---|---|"]
    thesis_met = thesis_pairs = ratio_met = ratio_pairs = t5_met = t5_sets = set_met = set_count = 0
    missed: list[str] = []
    set_missed: list[str] = []
    for name in sets:
        own, ekf, thesis = mean_rms(name, best), mean_rms(name, "ekf"), load_config(name).thesis
        if own is None:
            continue
        met = ["yes" if v <= t else "no" for v, t in zip(own, thesis.rms_m, strict=True)] if thesis else ["n/a"] * 3
        thesis_met += met.count("yes")
        thesis_pairs += 3 if thesis else 0
        ratio = own / ekf if ekf is not None else np.full(3, np.nan)
        for axis, r in zip("xyz", ratio, strict=True):
            if np.isfinite(r):
                ratio_pairs += 1
                ratio_met += bool(r <= EKF_RATIO_GOAL)
                if r > EKF_RATIO_GOAL:
                    missed.append(f"{name} {axis} ({r:.2f})")
        whole = position_rms(name, best) / position_rms(name, "ekf")
        if math.isfinite(whole):
            set_count += 1
            set_met += bool(whole <= EKF_RATIO_GOAL)
            if whole > EKF_RATIO_GOAL:
                set_missed.append(f"{name} ({whole:.2f})")
        t5 = [float(np.nanmean([r["t5"] for r in rows[(name, k)]])) if (name, k) in rows else math.nan
              for k in (best, "ekf")]
        t5_sets += 1
        t5_met += bool(t5[0] <= T5_GOAL_S)
        lines.append(f"| {name} | {' / '.join(met)} | {' / '.join(f'{r:.2f}' for r in ratio)} | {whole:.2f} | "
                     f"{_time_cell(t5[0])} / {_time_cell(t5[1])} |")
    lines += ["", f"- at most the thesis's RMS: {thesis_met} of {thesis_pairs} set-axis pairs"]
    for exp, printed in THESIS_AVERAGES_M.items():
        members = [name for name in list_experiments() if name.startswith(exp)]
        values = [mean_rms(name, best) if name in sets else None for name in members]
        if any(v is None for v in values):
            lines.append(f"- {exp} averages: not judged (the study ran {sum(v is not None for v in values)} of its "
                         f"{len(members)} sets)")
            continue
        avg = np.mean(values, axis=0)
        verdict = "beaten on every axis" if np.all(avg < printed) else "not beaten on every axis"
        lines.append(f"- {exp} averages: {' / '.join(f'{1000 * v:.2f}' for v in avg)} mm against the printed "
                     f"{' / '.join(f'{1000 * v:.1f}' for v in printed)} mm: {verdict}")
    lines.append(f"- within {EKF_RATIO_GOAL:g}x of the EKF's RMS: {ratio_met} of {ratio_pairs} set-axis pairs"
                 + (f"; not {', '.join(missed)}" if missed else ""))
    lines.append(f"- within {EKF_RATIO_GOAL:g}x of the EKF's RMS of abs(e) (the position error, all axes together): "
                 f"{set_met} of {set_count} sets" + (f"; not {', '.join(set_missed)}" if set_missed else ""))
    lines += [f"- to 5 cm within {T5_GOAL_S:g} s: {t5_met} of {t5_sets} sets", ""]
    return lines
