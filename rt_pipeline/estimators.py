"""The estimators the workstation can run, and running each of them on the measurements of one recording.

Kinds (``observer.estimator`` in a config, or ``rtp reproduce --estimators``):

* ``thesis``: the UIO with the set's printed K and Y;
* ``lmi``: the UIO with gains from Eq. 3-23 (``rt_pipeline.core.lmi_design``, A nominal);
* ``scheduled``: the UIO with gains scheduled on the measured velocities over the set's motion box, one common
  Lyapunov matrix for every vertex (``rt_pipeline.core.scheduling``; quadratic stability under any variation of
  the velocities inside the box);
* ``riccati`` (the default): the UIO with its gain K(t) from the Riccati equation of its decoupled error system
  (``rt_pipeline.core.riccati_uio``): A(t) from the measured velocities and the estimate, the noise from the
  sensor model as the EKF's; the unknown input stays decoupled (M D = 0), so it is not told whether the target
  moves; its gain follows the velocity that carries the depth and falls as the depth is learnt; in the UUB case
  it decouples the image axis the camera moves slower along (``decoupled_D``);
* ``ekf``: an extended Kalman filter on the same state (``rt_pipeline.core.ekf``) whose noise comes from the
  sensor model: pixel noise ``camera.pixel_noise_px``, velocity noise ``VELOCITY_NOISE`` (the encoder-derived
  velocities' measured error, issue 6), and for a moving target a random-walk target velocity along the
  direction the riccati UIO decouples (``decoupled_D``: D, or in the UUB case the camera's slower axis; it is
  not told that the target moves, nor how).

Every estimator has the UIO's interface: ``reset(t, y, x3_hat)``, ``update(t, y, velocity) -> status``,
``x_hat``, ``position``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from rt_pipeline.config import ExperimentConfig

KINDS = ("thesis", "lmi", "scheduled", "riccati", "ekf")
#: the error of the velocities sent over serial (encoder differences through the Jacobian), m/s and rad/s RMS
VELOCITY_NOISE = (0.004, 0.004)
#: the initial depth uncertainty (1/m, one sigma of x3 = 1/Z) of the EKF and the Riccati UIO
INITIAL_X3_SIGMA = 0.5


class EstimatorUnavailableError(Exception):
    """The estimator cannot be built for this set (e.g. its motion box has no common Lyapunov matrix)."""


def make_estimator(cfg: ExperimentConfig, kind: str):
    """An estimator of the given kind for the config (see the module docstring)."""
    from rt_pipeline.experiment import make_gains, make_observer

    if kind == "thesis":
        return make_observer(cfg, make_gains(cfg, gains="thesis", find_max_beta=False).matrices)
    if kind == "lmi":
        return make_observer(cfg, make_gains(cfg, gains="design", find_max_beta=False).matrices)
    if kind == "scheduled":
        return _scheduled(cfg)
    if kind == "riccati":
        return _riccati(cfg)
    if kind == "ekf":
        return _ekf(cfg)
    raise ValueError(f"unknown estimator {kind!r}; one of {KINDS}")


def _scheduled(cfg: ExperimentConfig):
    from rt_pipeline.core.scheduling import (
        PolytopeInfeasibleError,
        PolytopeOptions,
        ScheduledGains,
        ScheduledObserver,
        VelocityBox,
        design_polytopic,
    )

    cm = cfg.camera_motion
    box = VelocityBox.around(cm.linear_mps, cm.angular_radps, cm.linear_amplitude_mps, cm.angular_amplitude_radps)
    try:
        design = design_polytopic(box, cfg.observer.D, PolytopeOptions(beta=float(cfg.observer.beta),
                                                                       uub=cfg.observer.uub))
    except PolytopeInfeasibleError as exc:
        raise EstimatorUnavailableError(f"scheduled: no common Lyapunov matrix: {exc}") from None
    limits = cfg.bounds.x3 if cfg.observer.clamp_depth else None
    return ScheduledObserver(ScheduledGains(design), substep_s=cfg.observer.substep_s,
                             hold=cfg.observer.measurement_hold, x3_limits=limits)


def decoupled_D(cfg: ExperimentConfig) -> tuple[tuple[float], ...]:
    """The unknown input's direction as the riccati UIO decouples it and the EKF random-walks it: the config's D,
    but in the UUB case (``observer.uub``: the target moves along both image axes, Theorem 3.2; only one can be
    decoupled) with ``observer.uub_decoupling = "slower_axis"``, the image axis along which the camera's nominal
    speed is smaller. The other axis then carries the depth: its error rate grows with that axis's parallax
    velocity |v_c,i| while the target's motion along it (the same speed bound on either axis) is the bounded
    disturbance, so the bound on the error, disturbance over rate, is the smaller one. The thesis made this
    choice for Set 4 of Experiment I (D = e2 with v_cy about 0). Chosen from the config, not from runs."""
    D = cfg.observer.D
    if not (cfg.observer.uub and cfg.observer.uub_decoupling == "slower_axis"):
        return D
    vx, vy = (abs(v) for v in cfg.camera_motion.linear_mps[:2])
    return ((1.0,), (0.0,), (0.0,)) if vx <= vy else ((0.0,), (1.0,), (0.0,))


def _riccati(cfg: ExperimentConfig):
    from rt_pipeline.core.riccati_uio import RiccatiObserver, RiccatiOptions

    options = RiccatiOptions(pixel_noise_px=cfg.camera.pixel_noise_px, K_c=cfg.camera.K_c,
                             frame_interval_s=1.0 / cfg.camera.frame_rate_hz, velocity_noise_mps=VELOCITY_NOISE[0],
                             angular_velocity_noise_radps=VELOCITY_NOISE[1], initial_x3_sigma=INITIAL_X3_SIGMA)
    try:
        return RiccatiObserver(decoupled_D(cfg), options, substep_s=cfg.observer.substep_s,
                               hold=cfg.observer.measurement_hold,
                               x3_limits=cfg.bounds.x3 if cfg.observer.clamp_depth else None)
    except ValueError as exc:
        raise EstimatorUnavailableError(f"riccati: {exc}") from None


def _ekf(cfg: ExperimentConfig):
    from rt_pipeline.core.ekf import EKFOptions, ExtendedKalmanFilter, target_axes_from_D

    moving = cfg.experiment.object == "moving"
    extra = {}
    if moving:  # the target's speed bound over a few seconds sets the random walk's intensity
        v_max = max(cfg.bounds.object_speed_max_mps, 0.05)
        q, sigma0 = target_axes_from_D(decoupled_D(cfg), (v_max / 3.0) ** 2, v_max)
        extra = {"target_model": "random_walk", "q_target": q, "initial_target_velocity_sigma_mps": sigma0}
    options = EKFOptions(pixel_noise_px=cfg.camera.pixel_noise_px, K_c=cfg.camera.K_c,
                         velocity_noise_mps=VELOCITY_NOISE[0], angular_velocity_noise_radps=VELOCITY_NOISE[1],
                         initial_x3_sigma=INITIAL_X3_SIGMA,
                         x3_limits=cfg.bounds.x3 if cfg.observer.clamp_depth else None, **extra)
    return ExtendedKalmanFilter(options, 1.0 / cfg.camera.frame_rate_hz)


# -- on a recording --------------------------------------------------------------------------------------------
@dataclass
class EstimatorRun:
    kind: str
    t_s: np.ndarray  # frame times from the first tracked frame
    position: np.ndarray  # (n, 3), NaN before the first tracked frame
    update_us: float  # median compute time per frame
    note: str = ""

    def scored(self, recorded):
        """The recording's ``RunAnalysis`` with this estimator's estimates in place of the workstation's."""
        return replace(recorded, estimate=self.position, valid=np.all(np.isfinite(self.position), axis=1))


def run_on_recording(rec, cfg: ExperimentConfig, kind: str, pixels=None, velocities=None) -> EstimatorRun:
    """The estimator on the recording's own measurements: the tracked pixel of each frame (the tracker is
    deterministic, so these are exactly what the workstation measured), normalised through the configured Kc,
    and the velocity samples the workstation had received by then (``Estimate.velocities_used``).

    ``pixels`` (one [u, v] per estimate) and ``velocities`` (records like ``rtp/workstation/velocity``'s) replace
    the recorded ones, e.g. by the true projection or the true twist (``benchmarks/bias_breakdown.py``)."""
    import time

    from rt_pipeline.core.tracker import MarkerTracker
    from rt_pipeline.core.velocity_buffer import VelocityBuffer
    from rt_pipeline.nodes.workstation import tracker_config
    from rt_pipeline.wire.messages import Estimate

    estimator = make_estimator(cfg, kind)
    tracker = MarkerTracker(tracker_config(cfg), np.array(cfg.camera.K_c))
    if velocities is None:
        velocities = rec.topics.get("rtp/workstation/velocity", [])
    buffer = VelocityBuffer()
    fed = 0
    t_first = None
    last_ns = 0
    out, times, costs = [], [], []
    gap_ns = cfg.observer.max_measurement_gap_s * 1e9
    for k, e in enumerate(rec.topics.get("rtp/observer/estimate", [])):
        while fed < min(e.get("velocities_used", 0), len(velocities)):
            v = velocities[fed]
            buffer.add(v["sample_time_ns"], (*v["v_c"], *v["omega"]))
            fed += 1
        t_ns = e["sample_time_ns"]
        if not e["flags"] & Estimate.FLAG_NO_MEASUREMENT:
            y = tracker.normalise(*(e["pixel"] if pixels is None else pixels[k]))
            start = time.perf_counter_ns()
            if t_first is None:
                t_first = t_ns
                estimator.reset(0.0, y, 1.0 / cfg.observer.initial_depth_m)
            elif t_ns - last_ns > gap_ns:
                estimator.reset((t_ns - t_first) / 1e9, y, estimator.x_hat[2])
            else:
                estimator.update((t_ns - t_first) / 1e9, y, buffer.callable_s(t_first))
            costs.append((time.perf_counter_ns() - start) / 1e3)
            last_ns = t_ns
        times.append(t_ns)
        out.append(estimator.position if t_first is not None else (np.nan,) * 3)
    t0 = t_first if t_first is not None else 0
    return EstimatorRun(kind, (np.array(times, dtype=float) - t0) / 1e9, np.array(out, dtype=float),
                        float(np.median(costs)) if costs else float("nan"))


# -- the study: every estimator on the same recordings --------------------------------------------------------
#: the judged seeds start here; nothing was tuned on emulated runs (the designs use the model and the sensor
#: model only), and any future tuning must use seeds below this
JUDGED_SEED0 = 100
#: the seed of the calibration run whose recording gives the re-estimated Kc (kept apart from the judged seeds)
CALIBRATION_SEED = 0
KC_CHOICES = ("reestimated", "calibrated")


def thesis_kc(out_dir, duration_s: float | None = None) -> tuple[np.ndarray, float]:
    """The thesis's procedure (Section 5.1): Kc re-estimated by least squares (Eq. 2-15) from a lockstep run of
    exp1_set1 (static point, seed ``CALIBRATION_SEED``), "used for the entire experiments". Returns (Kc, the pixel
    residual RMS)."""
    import dataclasses
    from pathlib import Path

    from rt_pipeline.config import load_config
    from rt_pipeline.experiment import make_gains
    from rt_pipeline.launch import run_lockstep
    from rt_pipeline.reproduce import _with_duration, recovered_kc

    cfg = _with_duration(load_config("exp1_set1"), duration_s)
    cfg = dataclasses.replace(cfg, observer=dataclasses.replace(cfg.observer, estimator="uio"))
    path = Path(out_dir) / f"exp1_set1_calibration_seed{CALIBRATION_SEED}.mcap"
    run_lockstep(cfg, make_gains(cfg, find_max_beta=False).matrices, seed=CALIBRATION_SEED, recording=path)
    try:
        return recovered_kc(path)
    finally:
        path.unlink()


def compare(sets: list[str], seeds: int, kinds: tuple[str, ...], out_dir, duration_s: float | None = None,
            progress: bool = True, kc: str = "reestimated") -> str:
    """Lockstep runs of each set (designed gains in the loop, every stream recorded), then each estimator on
    each recording's measurements; a markdown table per set and axis beside the thesis, and a figure per set.

    ``kc``: the Kc the workstation and every estimator use: ``reestimated`` (the thesis's procedure, as its
    Tables 5-3/5-4 were made: ``thesis_kc``) or ``calibrated`` (the configured one)."""
    import dataclasses
    from pathlib import Path

    from rt_pipeline.analysis import analyse
    from rt_pipeline.config import load_config
    from rt_pipeline.io.recorder import FRAME_TOPIC, read_recording
    from rt_pipeline.launch import run_lockstep
    from rt_pipeline.reproduce import _Progress, _with_duration

    if kc not in KC_CHOICES:
        raise ValueError(f"kc must be one of {KC_CHOICES}, got {kc!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    K = None
    if kc == "reestimated":
        K, residual = thesis_kc(out_dir, duration_s)
        kc_note = (f"Kc re-estimated by Eq. 2-15 from exp1_set1 (seed {CALIBRATION_SEED}, residual {residual:.3f} px), "
                   f"used for every set as in the thesis: f = {K[0, 0]:.2f}, alpha f = {K[1, 1]:.2f}, "
                   f"cx = {K[0, 2]:.2f}, cy = {K[1, 2]:.2f}.")
    else:
        kc_note = "Kc: the configured (calibrated) one."
    rows: dict[tuple[str, str], list[dict]] = {}
    curves: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    notes: dict[tuple[str, str], str] = {}
    with _Progress(progress, len(sets) * seeds) as bar:
        for name in sets:
            cfg = _with_duration(load_config(name), duration_s)
            if K is not None:
                cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, K_c=tuple(map(tuple, K))))
            from rt_pipeline.experiment import make_gains

            gains = make_gains(cfg, find_max_beta=False)
            if decoupled_D(cfg) != cfg.observer.D and {"riccati", "ekf"} & set(kinds):
                axis = "x" if decoupled_D(cfg)[0][0] else "y"
                notes[(name, "decoupling")] = (
                    f"riccati and ekf: the unknown input along image {axis} (observer.uub_decoupling = slower_axis: "
                    f"the camera's slower axis in this UUB set), the other estimators along D = "
                    f"{[row[0] for row in cfg.observer.D]}")
            for k in range(seeds):
                seed = JUDGED_SEED0 + k
                bar.describe(f"{name} seed {seed}")
                path = out_dir / f"{name}_seed{seed}.mcap"
                run_lockstep(cfg, gains.matrices, seed=seed, recording=path, gains=gains.source)
                rec = read_recording(path, skip=(FRAME_TOPIC,))  # the estimators take the tracked pixels
                base = analyse(rec)
                for kind in kinds:
                    try:
                        run = run_on_recording(rec, cfg, kind)
                    except EstimatorUnavailableError as exc:
                        notes[(name, kind)] = str(exc)
                        continue
                    a = run.scored(base)
                    rows.setdefault((name, kind), []).append(
                        {"rms": a.rms_m, "t5": a.time_to(0.05), "t2": a.time_to(0.02), "us": run.update_us})
                    if k == 0:
                        curves.setdefault(name, {})[kind] = (a.t_s, np.linalg.norm(a.error, axis=1))
                path.unlink()
                bar.advance()
    figures = {name: _figure(name, c, out_dir / f"{name}_estimators.png") for name, c in curves.items()}
    return _markdown(sets, kinds, seeds, rows, notes, figures, kc_note)


def _figure(name: str, curves: dict, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for kind, (t, e) in curves.items():
        ax.semilogy(t, e, label=kind, lw=1.2)
    for level in (0.05, 0.02):
        ax.axhline(level, color="grey", lw=0.6, ls="--")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|estimate - truth| (m)")
    ax.set_title(f"{name}: estimation error, seed {JUDGED_SEED0}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _markdown(sets, kinds, seeds, rows, notes, figures, kc_note: str = "") -> str:
    from rt_pipeline.config import load_config

    lines = [f"# Estimators on identical recordings ({seeds} judged seeds from {JUDGED_SEED0}, lockstep)", "",
             "RMS over t >= settle (mm, mean +- spread over seeds); times to 5 cm and 2 cm (s, mean; nan: not "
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
        for kind in kinds:
            rs = rows.get((name, kind))
            if not rs:
                lines.append(f"| {kind} | {notes.get((name, kind), 'not run')} | | | | | |")
                continue
            rms = np.array([r["rms"] for r in rs], dtype=float) * 1000
            cells = [f"{np.nanmean(rms[:, i]):.2f} +- {np.nanstd(rms[:, i]):.2f}" for i in range(3)]
            t5 = np.nanmean([r["t5"] for r in rs]) if any(np.isfinite(r["t5"]) for r in rs) else float("nan")
            t2 = np.nanmean([r["t2"] for r in rs]) if any(np.isfinite(r["t2"]) for r in rs) else float("nan")
            us = np.nanmedian([r["us"] for r in rs])
            lines.append(f"| {kind} | {cells[0]} | {cells[1]} | {cells[2]} | {t5:.2f} | {t2:.2f} | {us:.0f} |")
        for note in ("decoupling",):
            if (name, note) in notes:
                lines += ["", notes[(name, note)]]
        if name in figures:
            lines += ["", f"![{name}]({figures[name].name})"]
        lines.append("")
    return "\n".join(lines + goal_summary(sets, rows))


#: Tables 5-3 and 5-4's averages as printed (m; Table 5-3's z is printed 0.0221, its four sets average 0.0321)
THESIS_AVERAGES_M = {"exp1": (0.0046, 0.0145, 0.0221), "exp2": (0.0174, 0.0136, 0.0621)}
#: the study's goals (issue 9): at most the thesis's RMS, within this factor of the EKF's, 5 cm within this time
EKF_RATIO_GOAL, T5_GOAL_S = 1.5, 2.0


def goal_summary(sets: list[str], rows: dict[tuple[str, str], list[dict]]) -> list[str]:
    """Markdown lines judging the default estimator (``observer.estimator`` of the sets) on the study's goals:
    the thesis's RMS per set and axis, the thesis's averages per experiment (sets missing from the study count
    as missing), the EKF's RMS within ``EKF_RATIO_GOAL`` and 5 cm within ``T5_GOAL_S``. Empty without it or the
    EKF in the study."""
    from rt_pipeline.config import list_experiments, load_config

    if not sets:
        return []
    best = load_config(sets[0]).observer.estimator
    if not any((name, best) in rows for name in sets) or not any((name, "ekf") in rows for name in sets):
        return []

    def mean_rms(name: str, kind: str) -> np.ndarray | None:
        rs = rows.get((name, kind))
        return np.nanmean(np.array([r["rms"] for r in rs], dtype=float), axis=0) if rs else None

    def position_rms(name: str, kind: str) -> float:
        """The RMS of |e| (all axes together: the root of the per-axis mean squares), mean over seeds."""
        rs = rows.get((name, kind))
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
                     f"{t5[0]:.2f} / {t5[1]:.2f} |")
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
