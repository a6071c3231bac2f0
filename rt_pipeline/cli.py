"""The ``rtp`` command: one subcommand per task, each a thin layer over the package (``rtp --help``).

    rtp run [CONFIG] [--mode realtime|lockstep] [--estimator NAME] [--duration S] [--seed N] [--out DIR]
    rtp report LOG | rtp replay LOG [--estimator recorded|NAME] [--beta B]
    rtp simulate [CONFIG] [--estimator NAME] [--a thesis|nominal] [--beta B] [--noise-px PX] [--ideal]
    rtp design CONFIG [--a thesis|nominal] [--beta B] [--uub]   |   rtp calibrate CSV
    rtp reproduce [--estimators lmi,thesis] [--mode lockstep|realtime] [--seeds N] [--sets A,B]
    rtp compare [--estimators thesis,lmi,scheduled,riccati,ekf] [--seeds N] [--sets A,B] [--kc KC]
    rtp bench [CONFIG] | rtp soak [CONFIG] | rtp list

Estimator names are those of ``observer.estimator`` (``rt_pipeline.experiment.estimators``). Every error the
user can cause (``rt_pipeline.errors.UserError``: a bad config, command line or file, an infeasible design) ends
with one line on stderr and exit status 2, never a traceback; a run that fails (``LaunchError``) exits with 1.

Each subcommand imports the layers it uses inside its function ("lazy" at those imports): the solvers, zenoh,
OpenCV and matplotlib take one to two seconds to import, and ``rtp list`` or ``rtp calibrate`` need none of them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from rt_pipeline.errors import DesignError, LaunchError, UserError
from rt_pipeline.experiment.config import ESTIMATORS, ExperimentConfig, list_experiments, load_config

EXIT_USAGE = 2
EXIT_FAILED = 1


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, not usage + message
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        if np.iscomplexobj(value):
            return [[float(v.real), float(v.imag)] for v in value.ravel()]
        return _jsonable(value.tolist())
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.floating | np.integer):
        return _jsonable(value.item())
    return value


def _write_json(path: str, payload: dict) -> None:
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(json.dumps(_jsonable(payload), indent=2) + "\n")
    except OSError as exc:
        raise UserError(f"cannot write {path}: {exc.strerror}") from None


def _matrix_text(name: str, m: Any, fmt: str = "{:10.4f}") -> str:
    m = np.atleast_2d(np.asarray(m, dtype=float))
    rows = ["[" + " ".join(fmt.format(v) for v in row) + " ]" for row in m]
    pad = " " * (len(name) + 3)
    return f"{name} = " + f"\n{pad}".join(rows)


def _with_duration(cfg: ExperimentConfig, duration_s: float | None) -> ExperimentConfig:
    if duration_s is None:
        return cfg
    return dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=duration_s))


def _with_estimator(cfg: ExperimentConfig, estimator: str | None, a_matrix: str | None = None,
                    beta: float | None = None) -> ExperimentConfig:
    """The config with the estimator and the LMI design's options asked for. ``--a`` and ``--beta`` shape a
    design: given alone they mean the lmi estimator; with an estimator that does not design (riccati, ekf,
    thesis) they are refused."""
    if estimator is None and (a_matrix is not None or beta is not None):
        estimator = "lmi"
    observer = cfg.observer if estimator is None else dataclasses.replace(cfg.observer, estimator=estimator)
    if a_matrix is not None and observer.estimator != "lmi":
        raise UserError(f"--a shapes the LMI design: it needs --estimator lmi, not {observer.estimator}")
    if beta is not None and observer.estimator not in ("lmi", "scheduled"):
        raise UserError(f"--beta shapes a design: it needs --estimator lmi or scheduled, not {observer.estimator}")
    if a_matrix is not None:
        observer = dataclasses.replace(observer, a_matrix=a_matrix)
    if beta is not None:
        observer = dataclasses.replace(observer, beta=beta)
    return dataclasses.replace(cfg, observer=observer)


def _build_estimator(cfg: ExperimentConfig):
    """The config's estimator, built before a run starts, so that one that cannot be built is a one-line error."""
    from rt_pipeline.experiment.estimators import make_estimator  # lazy (module docstring)

    try:
        return make_estimator(cfg)
    except UserError as exc:
        raise UserError(f"{cfg.experiment.id}: estimator {cfg.observer.estimator}: {exc}") from None


def _names(text: str, allowed: Sequence[str], option: str, what: str) -> tuple[str, ...]:
    names = tuple(n for n in text.split(",") if n)
    for n in names:
        if n not in allowed:
            raise UserError(f"{option}: unknown {what} {n!r} (known: {', '.join(allowed)})")
    return names


def _sets(text: str | None) -> list[str]:
    known = list_experiments()
    return list(_names(text, known, "--sets", "set")) if text else known


# -- rtp design ------------------------------------------------------------------------------------------
def cmd_design(args: argparse.Namespace) -> int:
    # lazy (module docstring): the LMI solver stack
    from rt_pipeline.core.design.lmi import max_feasible_beta
    from rt_pipeline.core.design.uio_matrices import noise_response
    from rt_pipeline.experiment.gains import choose_A, make_gains

    cfg = load_config(args.config)
    D = np.array(cfg.observer.D)
    A = choose_A(cfg, args.a)
    try:
        gains = make_gains(cfg, "design", a_matrix=args.a, beta=args.beta, uub=args.uub or None)
    except DesignError as exc:
        if args.json:
            _write_json(args.json, {"feasible": False, "reason": str(exc), "condition": exc.condition,
                                    "max_feasible_beta": exc.max_beta, "A": A, "D": D})
        raise UserError(f"{cfg.experiment.id}: {exc}") from None
    d = gains.design
    assert d is not None and d.P is not None and d.check is not None
    m = gains.matrices
    x_op = (0.0, 0.0, 1.0 / cfg.scene.camera_height_m)
    u_op = cfg.camera_motion.twist(0.0)
    noise = noise_response(m, x_op, u_op, cfg.camera.K_c)
    max_beta = max_feasible_beta(A, D, d.options)
    eig_N = np.linalg.eigvals(m.N).astype(complex)  # always [re, im] pairs in the JSON
    out = sys.stdout
    print(f"{cfg.experiment.id}: LMI Eq. 3-23{' (UUB, X11 + I)' if d.options.uub else ''} feasible, "
          f"solver {d.solver}, {d.solve_time_s * 1e3:.0f} ms (build, solve, check)", file=out)
    print(f"A = {gains.a_matrix}, beta = {gains.beta:.4g} (largest feasible {max_beta:.4g}; bound-derived "
          f"sqrt(gamma1^2 + ||A||^2) = {gains.beta_derived[0]:.4g} with gamma1 = {gains.beta_derived[1]:.4g}, "
          f"||A|| = {gains.beta_derived[2]:.4g})", file=out)
    for name in ("A", "D", "K", "Y", "E", "M", "N", "L"):
        print(_matrix_text(name, getattr(m, name)), file=out)
    print(_matrix_text("P", d.P, "{:12.5g}"), file=out)
    print("eig(N)  = " + ", ".join(f"{v.real:.4f}{v.imag:+.4f}j" for v in eig_N), file=out)
    print("real error rates at the nominal point, eig(-KC + M df/dx) = "
          + ", ".join(f"{v.real:.4f}{v.imag:+.4f}j" for v in noise.error_rates), file=out)
    print(f"margins: LMI largest eigenvalue {d.check.lmi_max_eig:.3g} (< 0), P smallest eigenvalue "
          f"{d.check.p_min_eig:.3g} (> 0), max Re eig(N) {d.check.n_max_real_eig:.3g} (< 0), "
          f"|M D| {d.check.md_residual:.1e}, |N M + L C - M A| {d.check.identity_residual:.1e}", file=out)
    print(f"certified decay rate of V: {d.certified_decay_rate:.4g} 1/s", file=out)
    print(f"a 1 px error in v moves the depth estimate by {noise.depth_immediate_m[1] * 1e3:.2f} mm at once "
          f"(x3_hat = z3 - E32 y2, E32 = {m.E[2, 1]:.4g}) and {noise.depth_steady_m[1] * 1e3:.2f} mm once settled; "
          f"1 px in u: {noise.depth_immediate_m[0] * 1e3:.2f} mm / {noise.depth_steady_m[0] * 1e3:.2f} mm "
          f"(at Z = {cfg.scene.camera_height_m} m)", file=out)
    if args.json:
        _write_json(args.json, {
            "feasible": True, "A": m.A, "C": m.C, "D": m.D, "K": m.K, "Y": m.Y, "E": m.E, "M": m.M,
            "N": m.N, "L": m.L, "P": d.P, "eig_N": eig_N, "beta": gains.beta, "solver": d.solver,
            "a_matrix": gains.a_matrix, "uub": d.options.uub, "max_feasible_beta": max_beta,
            "beta_derived": gains.beta_derived[0], "gamma1": gains.beta_derived[1],
            "gamma2": gains.beta_derived[2], "lmi_max_eig": d.check.lmi_max_eig, "p_min_eig": d.check.p_min_eig,
            "error_rates": noise.error_rates.astype(complex), "certified_decay_rate": d.certified_decay_rate,
            "depth_per_px_immediate_m": noise.depth_immediate_m, "depth_per_px_steady_m": noise.depth_steady_m,
            "solve_time_s": d.solve_time_s,
        })
    return 0



# -- rtp calibrate ---------------------------------------------------------------------------------------
def cmd_calibrate(args: argparse.Namespace) -> int:
    from rt_pipeline.core.vision.calibration import calibrate  # lazy (module docstring)
    from rt_pipeline.io.correspondences import read_correspondences

    m, pixels = read_correspondences(args.csv)
    try:
        result = calibrate(m, pixels)
    except ValueError as exc:
        raise UserError(f"{args.csv}: {exc}") from None
    f, af, cx, cy = result.theta
    sf, saf, scx, scy = result.theta_std
    print(f"{args.csv}: {result.n} correspondences, Eq. 2-15 least squares")
    print(_matrix_text("Kc", result.K_c, "{:12.4f}"))
    print(f"f = {f:.4f} +- {sf:.4f} px, alpha f = {af:.4f} +- {saf:.4f} px, cx = {cx:.4f} +- {scx:.4f} px, "
          f"cy = {cy:.4f} +- {scy:.4f} px")
    print(f"pixel residual RMS = {result.residual_rms_px:.4f} px")
    if args.json:
        _write_json(args.json, {"K_c": result.K_c, "theta": result.theta, "theta_std": result.theta_std,
                                "residual_rms_px": result.residual_rms_px, "n": result.n})
    return 0


# -- rtp simulate ----------------------------------------------------------------------------------------
def cmd_simulate(args: argparse.Namespace) -> int:
    from rt_pipeline.launch.closed_form import run_synthetic  # lazy (module docstring)

    cfg = _with_estimator(load_config(args.config), args.estimator, args.a, args.beta)
    estimator = _build_estimator(cfg)
    started = time.perf_counter()
    run = run_synthetic(cfg, estimator, seed=args.seed, pixel_noise_px=args.noise_px, ideal=args.ideal,
                        duration_s=args.duration)
    elapsed = time.perf_counter() - started
    rms = run.rms_m
    thesis = np.array(cfg.thesis.rms_m) if cfg.thesis else np.full(3, np.nan)
    measurement = "exact state (ideal)" if args.ideal else (
        f"pixels through K_c_true + {run.pixel_noise_px:g} px noise, normalised with K_c")
    o = cfg.observer
    design = f" (A {o.a_matrix}, beta {o.beta:.4g})" if o.estimator == "lmi" and o.beta != "derived" else ""
    print(f"{cfg.experiment.id} ({cfg.experiment.title}): closed-form camera and target motion, "
          f"{run.t[-1]:.1f} s at {cfg.camera.frame_rate_hz:g} Hz, {measurement}; estimator: {o.estimator}{design}"
          f"; {elapsed:.2f} s")
    print(f"{'':14s}{'x':>10s}{'y':>10s}{'z':>10s}")
    print(f"{f'RMS t>={cfg.experiment.settle_s:g}s (m)':14s}" + "".join(f"{v:10.4f}" for v in rms))
    print(f"{'thesis (m)':14s}" + "".join(f"{v:10.4f}" for v in thesis))
    t5, t2 = run.time_to(0.05), run.time_to(0.02)
    e_end = float(np.linalg.norm(run.error[-1]))
    e0 = float(np.linalg.norm(run.error[0]))
    print(f"|e| from {e0:.3f} m to {e_end:.4f} m; stays below 5 cm from t = {t5:.2f} s, below 2 cm from "
          f"t = {t2:.2f} s (nan: not by the end)")
    figure = None
    if args.out and not args.no_plot:
        from rt_pipeline.study.figures import plot_run  # lazy (module docstring)

        figure = plot_run(run, Path(args.out) / f"{cfg.experiment.id}_simulate.png",
                          title=f"{cfg.experiment.id}: {cfg.experiment.title} ({o.estimator})")
        print(f"figure: {figure}")
    if args.json:
        _write_json(args.json, {
            "experiment": cfg.experiment.id, "mode": "closed_form", "seed": args.seed, "estimator": o.estimator,
            "duration_s": float(run.t[-1]), "settle_s": cfg.experiment.settle_s,
            "rms_m": dict(zip("xyz", rms, strict=True)), "thesis_rms_m": dict(zip("xyz", thesis, strict=True)),
            "time_to_5cm_s": t5, "time_to_2cm_s": t2, "final_error_m": e_end, "initial_error_m": e0,
            "pixel_noise_px": run.pixel_noise_px, "ideal": args.ideal, "figure": str(figure) if figure else None,
        })
    return 0


# -- rtp run, report, replay -----------------------------------------------------------------------------
def _finish_report(rec_path: Path, out_dir: Path, json_path: str | None, extra: dict | None = None) -> int:
    # lazy (module docstring): the recording's reader and the figure
    from rt_pipeline.io.recorder import FRAME_TOPIC, read_recording
    from rt_pipeline.study.analysis import analyse, report_text
    from rt_pipeline.study.figures import plot_recording

    try:
        analysis = analyse(read_recording(rec_path, skip=(FRAME_TOPIC,)))  # the report needs no pixels
    except (OSError, ValueError, KeyError) as exc:
        raise UserError(f"{rec_path}: cannot analyse the recording: {exc}") from None
    print(report_text(analysis))
    figure = plot_recording(analysis, out_dir / f"{analysis.experiment}_{analysis.mode}_seed{analysis.seed}.png")
    print(f"recording: {rec_path}\nfigure: {figure}")
    if json_path:
        _write_json(json_path, {**analysis.summary(), **(extra or {}), "figure": str(figure)})
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    cfg = _with_estimator(_with_duration(load_config(args.config), args.duration), args.estimator)
    estimator = _build_estimator(cfg)  # its design is start-up, before the run's clock
    out_dir = Path(args.out)
    rec_path = out_dir / f"{cfg.experiment.id}_{args.mode}_seed{args.seed}.mcap"
    if args.mode == "lockstep":
        from rt_pipeline.launch.lockstep import prepare_lockstep, run_lockstep  # lazy (module docstring)

        prepare_lockstep(cfg)  # imports and compiled kernels are start-up too
        started = time.perf_counter()
        print(f"{cfg.experiment.id}: lockstep run ({cfg.experiment.duration_s:g} s on a simulated clock), "
              f"estimator: {cfg.observer.estimator}", flush=True)
        run_lockstep(cfg, seed=args.seed, recording=rec_path, estimator=estimator)
    else:
        from rt_pipeline.launch.realtime import run_realtime  # lazy (module docstring)

        started = time.perf_counter()
        try:
            run_realtime(cfg, seed=args.seed, recording=rec_path, status=not args.quiet)
        except LaunchError as exc:
            print(f"rtp run: {exc}", file=sys.stderr)
            if rec_path.exists():
                print(f"rtp run: the recording so far is kept: {rec_path}", file=sys.stderr)
            return EXIT_FAILED
    elapsed = time.perf_counter() - started
    print(f"run took {elapsed:.1f} s")
    return _finish_report(rec_path, out_dir, args.json, {"wall_time_s": elapsed})


def cmd_report(args: argparse.Namespace) -> int:
    return _finish_report(Path(args.log), Path(args.out) if args.out else Path(args.log).parent, args.json)


def cmd_replay(args: argparse.Namespace) -> int:
    # lazy (module docstring): the recording's reader and the workstation
    from rt_pipeline.io.recorder import read_recording
    from rt_pipeline.study.replay import replay

    if args.beta is not None and args.estimator not in ("recorded", "lmi", "scheduled"):
        raise UserError(f"--beta shapes a design: it needs --estimator lmi or scheduled, not {args.estimator}")
    try:
        rec = read_recording(args.log)
    except OSError as exc:
        raise UserError(f"{args.log}: {exc.strerror}") from None
    result = replay(rec, estimator=args.estimator, beta=args.beta)
    same = result.identical_to_recorded
    print(f"{args.log}: replayed {len(result.estimates)} frames with estimator {result.estimator}; "
          + ("estimates identical to the recorded ones" if same else
             f"largest difference from the recorded estimates {result.max_difference_m:.3g} m"))
    if args.json:
        _write_json(args.json, {"frames": len(result.estimates), "identical": same,
                                "max_difference_m": result.max_difference_m, "estimator": result.estimator})
    return 0


# -- rtp bench, soak -------------------------------------------------------------------------------------
def cmd_bench(args: argparse.Namespace) -> int:
    # lazy (module docstring): the real-time runtime
    from rt_pipeline.launch.bench import plot, print_table, run_bench
    from rt_pipeline.launch.soak import long_run_config

    cfg = load_config(args.config)
    if args.duration is not None and args.duration > cfg.experiment.duration_s:
        cfg = long_run_config(cfg, args.duration)  # the set's motion would carry the target out of view
        print(f"{cfg.experiment.id}: longer than the set ({args.duration:g} s): the camera's twist is swung about "
              "zero so the target stays in view", flush=True)
    else:
        cfg = _with_duration(cfg, args.duration)
    out_dir = Path(args.out)
    print(f"{cfg.experiment.id}: real-time pipeline for {cfg.experiment.duration_s:g} s with side baselines",
          flush=True)
    try:
        result = run_bench(cfg, out_dir, seed=args.seed, status=not args.quiet)
    except LaunchError as exc:
        print(f"rtp bench: {exc}", file=sys.stderr)
        return EXIT_FAILED
    print_table(result.report)
    figure = plot(result, Path(args.plot) if args.plot else out_dir / f"{cfg.experiment.id}_bench.png")
    print(f"figure: {figure}")
    if args.json:
        _write_json(args.json, {**result.report, "figure": str(figure)})
        print(f"json: {args.json}")
    return 0


def cmd_soak(args: argparse.Namespace) -> int:
    from rt_pipeline.launch.soak import run_soak  # lazy (module docstring)

    cfg = load_config(args.config)
    out_dir = Path(args.out)
    print(f"{cfg.experiment.id}: soak for {args.duration:g} s with seeded faults (seed {args.seed})", flush=True)
    try:
        report = run_soak(cfg, args.duration, out_dir, seed=args.seed, status=not args.quiet)
    except LaunchError as exc:
        print(f"rtp soak: {exc}", file=sys.stderr)
        return EXIT_FAILED
    for name, check in report["checks"].items():
        detail = {k: v for k, v in check.items() if k != "ok"}
        print(f"{'ok  ' if check['ok'] else 'FAIL'} {name}: {json.dumps(_jsonable(detail))[:300]}")
    if args.json:
        _write_json(args.json, report)
        print(f"json: {args.json}")
    return 0 if report["ok"] else EXIT_FAILED


# -- rtp reproduce, compare, list ------------------------------------------------------------------------
def _print_summary(text: str, path: Path) -> int:
    """Write a markdown summary, print it and where it is; exit status 0."""
    path.write_text(text + "\n")
    print(text)
    print(f"summary: {path}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from rt_pipeline.study.reproduce import reproduce  # lazy (module docstring)

    out = Path(args.out)
    estimators = _names(args.estimators, ESTIMATORS, "--estimators", "estimator")
    text = reproduce(_sets(args.sets), args.seeds, estimators, out, args.mode, args.duration,
                     progress=not args.quiet, keep_recordings=args.keep_recordings)
    return _print_summary(text, out / "summary.md")


def cmd_compare(args: argparse.Namespace) -> int:
    from rt_pipeline.study.compare import compare  # lazy (module docstring)

    out = Path(args.out)
    estimators = _names(args.estimators, ESTIMATORS, "--estimators", "estimator")
    text = compare(_sets(args.sets), args.seeds, estimators, out, args.duration, progress=not args.quiet, kc=args.kc)
    return _print_summary(text, out / "estimators.md")


def cmd_list(args: argparse.Namespace) -> int:
    for name in list_experiments():
        cfg = load_config(name)
        print(f"{name:10s} {cfg.experiment.thesis_section:6s} {cfg.experiment.title}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="rtp", description="Emulated UIO structure-estimation lab (Jang 2012).")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    config_help = "experiment config: a path or a set name (default: exp2_set1; `rtp list`)"
    estimator_help = f"the estimator the workstation runs: {', '.join(ESTIMATORS)} (default: the config's)"

    p = sub.add_parser("design", help="design observer gains by the LMI of Eq. 3-23")
    p.add_argument("config", help="experiment config (path or set name, e.g. exp1_set1)")
    p.add_argument("--a", choices=("thesis", "nominal"), default=None, help="design matrix A (default: config)")
    p.add_argument("--beta", type=_positive_float, default=None, help="beta of Eq. 3-23 (default: config)")
    p.add_argument("--uub", action="store_true", help="UUB variant, X11 + I (Theorem 3.2)")
    p.add_argument("--json", metavar="PATH", help="write the design as JSON")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("calibrate", help="least-squares Kc from correspondences (Eq. 2-15)")
    p.add_argument("csv", help="CSV with columns m1, m2, u, v")
    p.add_argument("--json", metavar="PATH", help="write the result as JSON")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("simulate", help="run an estimator on closed-form camera and target motion")
    p.add_argument("config", nargs="?", default=None, help=config_help)
    p.add_argument("--estimator", choices=ESTIMATORS, default=None, help=estimator_help)
    p.add_argument("--a", choices=("thesis", "nominal"), default=None,
                   help="the LMI design's A (implies --estimator lmi)")
    p.add_argument("--beta", type=_positive_float, default=None,
                   help="beta of Eq. 3-23 (implies --estimator lmi unless scheduled is named)")
    p.add_argument("--seed", type=int, default=0, help="pixel-noise seed (default 0)")
    p.add_argument("--noise-px", type=_nonnegative_float, default=None, help="pixel noise (default: config)")
    p.add_argument("--ideal", action="store_true", help="measure the exact state instead of noisy pixels")
    p.add_argument("--duration", type=_positive_float, default=None, help="seconds (default: config)")
    p.add_argument("--out", metavar="DIR", default=None, help="write a figure into DIR")
    p.add_argument("--no-plot", action="store_true", help="no figure even with --out")
    p.add_argument("--json", metavar="PATH", help="write the result as JSON")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("run", help="run the emulated lab and the workstation, record, report")
    p.add_argument("config", nargs="?", default=None, help=config_help)
    p.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime",
                   help="realtime (default): one process per lab computer; lockstep: one process, simulated clock")
    p.add_argument("--estimator", choices=ESTIMATORS, default=None, help=estimator_help)
    p.add_argument("--duration", type=_positive_float, default=None, help="seconds (default: config)")
    p.add_argument("--seed", type=int, default=0, help="the run's seed (default 0)")
    p.add_argument("--out", metavar="DIR", default="out", help="recording, figure (default: out)")
    p.add_argument("--json", metavar="PATH", help="write the report as JSON")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("bench", help="latency of every stage of the real-time pipeline, beside bare baselines")
    p.add_argument("config", nargs="?", default=None, help=config_help)
    p.add_argument("--duration", type=_positive_float, default=None, help="seconds (default: config)")
    p.add_argument("--seed", type=int, default=0, help="the run's seed (default 0)")
    p.add_argument("--out", metavar="DIR", default="out/bench", help="(default: out/bench)")
    p.add_argument("--json", metavar="PATH", help="write the report as JSON")
    p.add_argument("--plot", metavar="PATH", help="PNG of the latency distributions (default: in --out)")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("soak", help="the real-time pipeline under seeded random faults; checks the books")
    p.add_argument("config", nargs="?", default=None, help=config_help)
    p.add_argument("--duration", type=_positive_float, default=60.0, help="seconds (default 60)")
    p.add_argument("--seed", type=int, default=0, help="the faults' seed (default 0)")
    p.add_argument("--out", metavar="DIR", default="out/soak", help="(default: out/soak)")
    p.add_argument("--json", metavar="PATH", help="write the report as JSON")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.set_defaults(func=cmd_soak)

    p = sub.add_parser("report", help="the report of a recorded run")
    p.add_argument("log", help="an MCAP recording of `rtp run`")
    p.add_argument("--out", metavar="DIR", default=None, help="where the figure goes (default: beside the log)")
    p.add_argument("--json", metavar="PATH", help="write the report as JSON")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("replay", help="re-run the workstation stages on a recording")
    p.add_argument("log", help="an MCAP recording of `rtp run`")
    p.add_argument("--estimator", choices=("recorded", *ESTIMATORS), default="recorded",
                   help="recorded (default): the one the run used; or another on the same measurements")
    p.add_argument("--beta", type=_positive_float, default=None,
                   help="beta of Eq. 3-23 (with the recorded estimator: the lmi design at this beta)")
    p.add_argument("--json", metavar="PATH", help="write the result as JSON")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("reproduce", help="the thesis's seven sets over several seeds, beside Tables 5-1 to 5-4")
    p.add_argument("--estimators", default="lmi,thesis",
                   help="comma-separated, each run in the workstation (default: lmi,thesis, the designed and the "
                        "printed gains)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep", help="(default: lockstep)")
    p.add_argument("--seeds", type=int, default=5, help="seeds per set, from 0 (default 5)")
    p.add_argument("--sets", default=None, help="comma-separated set names (default: all seven)")
    p.add_argument("--duration", type=_positive_float, default=None, help="seconds per run (default: the set's)")
    p.add_argument("--out", metavar="DIR", default="out/reproduce", help="(default: out/reproduce)")
    p.add_argument("--keep-recordings", action="store_true", help="keep every run's MCAP (about 80 MB each)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("compare", help="every estimator on the same lockstep recordings, beside the thesis")
    p.add_argument("--estimators", default=",".join(ESTIMATORS),
                   help=f"comma-separated (default: all: {','.join(ESTIMATORS)})")
    p.add_argument("--seeds", type=int, default=5, help="judged seeds per set, from 100 (default 5)")
    p.add_argument("--sets", default=None, help="comma-separated set names (default: all seven)")
    p.add_argument("--duration", type=_positive_float, default=None, help="seconds per run (default: the set's)")
    p.add_argument("--kc", choices=("reestimated", "calibrated"), default="reestimated",
                   help="the Kc every estimator uses; reestimated (default): by Eq. 2-15 from a calibration run of "
                        "exp1_set1, for every set, as the thesis did; calibrated: the configured one")
    p.add_argument("--out", metavar="DIR", default="out/compare", help="(default: out/compare)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("list", help="list the experiment configs")
    p.set_defaults(func=cmd_list)
    return parser


def _number(text: str, minimum: float, strict: bool) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value < minimum or (strict and value == minimum):
        bound = f"> {minimum:g}" if strict else f">= {minimum:g}"
        raise argparse.ArgumentTypeError(f"must be a finite number {bound}, got {text!r}")
    return value


def _positive_float(text: str) -> float:
    return _number(text, 0.0, strict=True)


def _nonnegative_float(text: str) -> float:
    return _number(text, 0.0, strict=False)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except UserError as exc:
        print(f"rtp {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"rtp {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `rtp design ... | head`: the reader left, which is not an error
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
