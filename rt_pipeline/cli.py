"""The ``rtp`` command: one subcommand per task, each a thin layer over the package (``rtp --help``).

    rtp run [CONFIG] [--mode realtime|lockstep] [--estimator NAME] [--duration S] [--seed N] [--out DIR]
    rtp report LOG [HOST_LOG ...] | rtp frames LOG --out DIR
    rtp replay LOG [--estimator recorded|NAME] [--beta B] [--frames URL]
    rtp simulate [CONFIG] [--estimator NAME] [--a thesis|nominal] [--beta B] [--noise-px PX] [--ideal]
    rtp design CONFIG [--a thesis|nominal] [--beta B] [--uub]
    rtp calibrate CSV | --from-recording LOG [--points encoders|truth] [--write-csv OUT.csv]
    rtp reproduce [--estimators lmi,thesis] [--mode lockstep|realtime] [--seeds N] [--sets A,B]
    rtp compare [--estimators thesis,lmi,scheduled,riccati,ekf] [--seeds N] [--sets A,B] [--kc KC]
    rtp bench [CONFIG] | rtp soak [CONFIG] | rtp doctor [CONFIG] [--seconds S] | rtp list
    rtp run CONFIG --listen tcp/ADDRESS:PORT --remote puma,two_link   # host a run whose robots are elsewhere
    rtp node ROLE [CONFIG] --connect tcp/ADDRESS:PORT --zenoh-config ROLE.json5 [--serial URL] [--out DIR]

Estimator names are those of ``observer.estimator`` (``rt_pipeline.experiment.estimators``). Every error the
user can cause (``rt_pipeline.errors.UserError``: a bad config, command line or file, an infeasible design) ends
with one line on stderr and exit status 2, never a traceback. ``rtp run`` and ``rtp report`` end with the run's
verdict (``rt_pipeline.study.verdict``): exit 0 ok, 3 degraded (0 with ``--accept-degraded``), 1 failed, which is
also the status of a run that could not be launched or was stopped (``LaunchError``).

Each subcommand imports the layers it uses inside its function ("lazy" at those imports): the solvers, zenoh,
OpenCV and matplotlib take one to two seconds to import, and ``rtp list`` or ``rtp calibrate`` need none of them.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import errno
import json
import math
import os
import stat
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

import numpy as np

from rt_pipeline.errors import DesignError, EstimatorUnavailableError, LaunchError, UserError
from rt_pipeline.experiment.config import (
    ESTIMATORS,
    SECTIONS,
    ExperimentConfig,
    config_from_dict,
    list_experiments,
    load_config,
)
from rt_pipeline.io.files import file_kind

if TYPE_CHECKING:
    from rt_pipeline.io.recorder import Recording

EXIT_USAGE = 2
EXIT_FAILED = 1
#: OS errors a user mends (space, permissions, a read-only disk): one line and EXIT_USAGE, not a traceback
USER_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOTDIR,
                         errno.EISDIR, errno.EEXIST, errno.ENAMETOOLONG})
MAX_SEED = 2**32 - 1
MAX_SEEDS = 1000
ACCEPT_HELP = ("exit 0 for a degraded run too (default: 3; the verdict and its reasons are printed either way); "
               "a failed run exits 1")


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


def _write_json(path: str | Path, payload: dict) -> None:
    """Write ``payload`` as JSON to ``path`` (parent folders are made). A regular file is replaced whole (written
    beside it, then renamed: a full disk leaves no half file); anything else (/dev/stdout) is written as it is.
    ``UserError`` naming the path when it cannot be written."""
    _write_text(path, json.dumps(_jsonable(payload), indent=2) + "\n")


def _write_text(path: str | Path, text: str) -> None:
    """``text`` into ``path`` as ``_write_json`` writes JSON."""
    target = Path(path)
    try:
        if target.is_symlink():  # the file it names is replaced, not the link
            target = target.resolve()
        target.parent.mkdir(parents=True, exist_ok=True)
        if target.exists() and not target.is_file():
            with target.open("w") as fh:
                fh.write(text)
            return
        part = target.with_name(f".{target.name}.{os.getpid()}.part")
        try:
            part.write_text(text)
            os.replace(part, target)
        finally:
            part.unlink(missing_ok=True)
    except OSError as exc:
        raise UserError(f"cannot write {path}: {exc.strerror or exc}") from None


def _matrix_text(name: str, m: Any, fmt: str = "{:10.4f}") -> str:
    m = np.atleast_2d(np.asarray(m, dtype=float))
    rows = ["[" + " ".join(fmt.format(v) for v in row) + " ]" for row in m]
    pad = " " * (len(name) + 3)
    return f"{name} = " + f"\n{pad}".join(rows)


def _since(t: float) -> str:
    """A time to converge for people: "from t = 1.23 s", or "not by the end" (NaN)."""
    return f"from t = {t:.2f} s" if math.isfinite(t) else "not by the end"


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


def _names_of(text: str, allowed: Sequence[str], option: str, what: str) -> tuple[str, ...]:
    """The comma-separated names of ``text`` (blanks around them and empty entries dropped), each one of
    ``allowed``, each once; ``UserError`` naming ``option`` for an unknown name or for no name at all."""
    names = tuple(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
    if not names:
        raise UserError(f"{option}: no {what} named in {text!r} (known: {', '.join(allowed)})")
    for n in names:
        if n not in allowed:
            raise UserError(f"{option}: unknown {what} {n!r} (known: {', '.join(allowed)})")
    return names


def _sets(text: str | None) -> list[str]:
    """The sets named by ``--sets`` (None: all of them)."""
    known = list_experiments()
    return known if text is None else list(_names_of(text, known, "--sets", "set"))


# -- files the user names ----------------------------------------------------------------------------------
def _input_file(path: str, what: str) -> Path:
    """``path`` if it is a regular file; ``UserError`` naming it otherwise. By its ``stat``: a FIFO, a device or
    a folder is refused before anything opens it (a read could wait for a writer, or never end)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    if not stat.S_ISREG(mode):
        raise UserError(f"{path}: {file_kind(mode)}, not {what}")
    return Path(path)


def _folder_problem(folder: Path) -> str | None:
    """Why no file can be made in ``folder`` or, when it does not exist yet, in the nearest folder above it that
    does (where it would be made); None when one can (tried: a temporary file made and removed)."""
    probe = folder
    try:
        while not probe.exists() and probe.parent != probe:
            probe = probe.parent
        if not probe.is_dir():
            return f"{probe} is not a folder"
        with tempfile.TemporaryFile(dir=probe):
            pass
    except (OSError, ValueError) as exc:
        return f"cannot write in {probe}: {getattr(exc, 'strerror', None) or exc}"
    return None


def _output_dir(path: str | Path, option: str = "--out") -> Path:
    """The folder ``path``, made if missing, once a file could be made in it; ``UserError`` naming ``option``
    and the path otherwise (an existing file, a read-only or full disk, no permission)."""
    target = Path(path)
    try:
        target.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise UserError(f"{option} {path}: exists and is not a folder") from None
    except OSError as exc:
        raise UserError(f"{option} {path}: cannot make the folder: {exc.strerror or exc}") from None
    problem = _folder_problem(target)
    if problem:
        raise UserError(f"{option} {path}: {problem}")
    return target


def _recording(path: str | Path, skip: Sequence[str] = ()) -> Recording:
    """The recording at ``path`` (``rt_pipeline.io.recorder.read_recording``) with its config checked by the
    loader (``config_from_dict``): ``RecordingError`` for a file that is no recording of rtp (or whose "rtp.run"
    facts are not JSON), ``ConfigError`` naming the file and the key for a recorded config the loader refuses.
    ``Recording.truncated`` says whether the file was cut short ("" when whole)."""
    from rt_pipeline.io.recorder import read_recording  # lazy (module docstring)

    rec = read_recording(path, skip=tuple(skip))
    config_from_dict(rec.config, f"{path} (rtp.config)")
    rec.run  # noqa: B018 - RecordingError now for run facts that are not JSON
    return rec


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
_CALIBRATE_DESCRIPTION = """\
Least-squares camera intrinsics Kc (Eq. 2-15: u = f m1 + cx, v = alpha f m2 + cy, zero skew) from
correspondences of a target's normalised coordinates and its tracked pixels. Two forms, exactly one of them:

  rtp calibrate CSV
      correspondences from a CSV file with a header row and the columns
        m1, m2  normalised coordinates X/Z, Y/Z of the target in the camera frame, from the known geometry
                (the robots' kinematics), not from the image
        u, v    the pixel where the tracker found the target in the same frame (px)
      one row per frame; other columns (frame, t_s, ...) are ignored; at least two rows.

  rtp calibrate --from-recording LOG [--points encoders|truth] [--write-csv OUT.csv]
      correspondences from a recording of `rtp run`: for each frame with a tracked pixel
      (rtp/observer/estimate), the target in the camera frame at the frame's exposure time, from the robot
      states interpolated to it (--points), gives m1 = X/Z, m2 = Y/Z; u, v is the tracked pixel.

Both print Kc, the 1-sigma error of each parameter, the pixel residual RMS and the number of correspondences;
from a recording also the recording's camera.K_c and, for the emulated camera, camera.K_c_true (the
intrinsics it renders with), with the fit's difference from each. docs/CALIBRATION.md gives the procedure."""


def _fit_kc(source: str, m: np.ndarray, pixels: np.ndarray):
    """Kc by Eq. 2-15 (``core.vision.calibration.calibrate``); ``UserError`` naming ``source`` when the
    correspondences do not determine it."""
    from rt_pipeline.core.vision.calibration import calibrate  # lazy (module docstring)

    try:
        return calibrate(m, pixels)
    except ValueError as exc:
        raise UserError(f"{source}: {exc}") from None


def _print_kc(result) -> None:
    """The report of a fit: Kc, each parameter with its 1-sigma error, the residual, the config line."""
    f, af, cx, cy = result.theta
    sf, saf, scx, scy = result.theta_std
    print(_matrix_text("Kc", result.K_c, "{:12.4f}"))
    print(f"f = {f:.4f} +- {sf:.4f} px, alpha f = {af:.4f} +- {saf:.4f} px, cx = {cx:.4f} +- {scx:.4f} px, "
          f"cy = {cy:.4f} +- {scy:.4f} px")
    print(f"pixel residual RMS = {result.residual_rms_px:.4f} px")
    print(f"for the config: [camera] K_c = [[{f:.4f}, 0.0, {cx:.4f}], [0.0, {af:.4f}, {cy:.4f}], [0.0, 0.0, 1.0]]")


def _kc_json(result) -> dict:
    return {"K_c": result.K_c, "theta": result.theta, "theta_std": result.theta_std,
            "residual_rms_px": result.residual_rms_px, "n": result.n}


def _kc_difference(name: str, what: str, K_fit: np.ndarray, K: np.ndarray) -> str:
    """Two lines: the config's ``name`` (``what`` it is) and the fit's difference from it, parameter by parameter."""
    d = K_fit - K
    return (f"{name} ({what}): f = {K[0, 0]:.4f}, alpha f = {K[1, 1]:.4f}, cx = {K[0, 2]:.4f}, "
            f"cy = {K[1, 2]:.4f} px\n  fit - {name}: f {d[0, 0]:+.4f}, alpha f {d[1, 1]:+.4f}, cx {d[0, 2]:+.4f}, "
            f"cy {d[1, 2]:+.4f} px")


def cmd_calibrate(args: argparse.Namespace) -> int:
    if (args.csv is None) == (args.from_recording is None):
        raise UserError("give a CSV of correspondences or --from-recording LOG, not both" if args.csv else
                        "give a CSV of correspondences (columns m1, m2, u, v) or --from-recording LOG")
    if args.csv is None:
        return _calibrate_recording(args)
    given = [option for option, value in (("--points", args.points), ("--write-csv", args.write_csv)) if value]
    if given:
        raise UserError(f"{' and '.join(given)} {'go' if len(given) > 1 else 'goes'} with --from-recording LOG, "
                        f"not with a CSV ({args.csv})")
    from rt_pipeline.io.correspondences import read_correspondences  # lazy (module docstring)

    _input_file(args.csv, "a CSV file")
    try:
        m, pixels = read_correspondences(args.csv)
    except csv.Error as exc:
        raise UserError(f"{args.csv}: not a CSV file of m1, m2, u, v: {exc}") from None
    result = _fit_kc(args.csv, m, pixels)
    print(f"{args.csv}: {result.n} correspondences, Eq. 2-15 least squares")
    _print_kc(result)
    if args.json:
        _write_json(args.json, _kc_json(result))
    return 0


def _calibrate_recording(args: argparse.Namespace) -> int:
    """``rtp calibrate --from-recording LOG``: the correspondences of ``study.calibration_run``, the same fit and
    report as from a CSV, and the recording's camera.K_c (and camera.K_c_true for the emulated camera) beside it."""
    # lazy (module docstring): the recording's reader and the analysis
    from rt_pipeline.io.correspondences import write_correspondences_csv
    from rt_pipeline.io.recorder import FRAME_TOPIC
    from rt_pipeline.study.calibration_run import POINT_SOURCES, correspondences_from_recording, emulated_camera

    log, points = args.from_recording, args.points or "encoders"
    rec = _recording(log, skip=(FRAME_TOPIC,))
    cfg = config_from_dict(rec.config, f"{log} (rtp.config)")
    if rec.truncated:
        print(f"{log}: {rec.truncated}; calibrating from what precedes the cut", flush=True)
    found = correspondences_from_recording(rec, points)
    c = found.correspondences
    if args.write_csv:
        try:
            written = write_correspondences_csv(args.write_csv, c, found.frame_times_s)
        except OSError as exc:
            raise UserError(f"--write-csv {args.write_csv}: cannot write: {exc.strerror or exc}") from None
    result = _fit_kc(f"{log} ({c.n} correspondences, points = {points})", c.m, c.pixels)
    camera_topic, target_topic, what = POINT_SOURCES[points]
    print(f"{log}: {result.n} correspondences, Eq. 2-15 least squares; m1, m2 from {what} ({camera_topic}, "
          f"{target_topic}), u, v tracked")
    skipped = [f"{k} {name}" for k, name in ((found.frames - found.tracked, "untracked"),
                                              (found.outside_states, "outside the robot states' time span"),
                                              (found.behind_camera, "with the target behind the camera")) if k]
    print(f"frames: {found.frames}, of which {c.n} used" + (f" ({', '.join(skipped)})" if skipped else ""))
    _print_kc(result)
    K_config = np.array(cfg.camera.K_c)
    print(_kc_difference("camera.K_c", "the recording's config: the Kc the workstation used", result.K_c, K_config))
    K_true = np.array(cfg.camera.K_c_true) if emulated_camera(cfg) else None
    if K_true is not None:
        print(_kc_difference("camera.K_c_true", "the intrinsics the emulated camera rendered with", result.K_c,
                             K_true))
    if args.write_csv:
        print(f"correspondences: {written}")
    if args.json:
        _write_json(args.json, {**_kc_json(result), "recording": str(log), "points": points, "frames": found.frames,
                                "tracked": found.tracked, "K_c_config": K_config, "K_c_true": K_true,
                                "csv": str(written) if args.write_csv else None})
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
    from rt_pipeline.experiment.estimators import gains_description  # lazy (module docstring)

    o = cfg.observer
    design = f" ({gains_description(cfg)})"
    print(f"{cfg.experiment.id} ({cfg.experiment.title}): closed-form camera and target motion, "
          f"{run.t[-1]:.1f} s at {cfg.camera.frame_rate_hz:g} Hz, {measurement}; estimator: {o.estimator}{design}"
          f"; {elapsed:.2f} s")
    print(f"{'':14s}{'x':>10s}{'y':>10s}{'z':>10s}")
    print(f"{f'RMS t>={cfg.experiment.settle_s:g}s (m)':14s}" + "".join(
        f"{v:10.4f}" if math.isfinite(v) else f"{'n/a':>10s}" for v in rms))
    if cfg.thesis:
        print(f"{'thesis (m)':14s}" + "".join(f"{v:10.4f}" for v in thesis))
    t5, t2 = run.time_to(0.05), run.time_to(0.02)
    e_end = float(np.linalg.norm(run.error[-1]))
    e0 = float(np.linalg.norm(run.error[0]))
    print(f"|e| from {e0:.3f} m to {e_end:.4f} m; stays below 5 cm {_since(t5)}, below 2 cm {_since(t2)}")
    figure = None
    if args.out and not args.no_plot:
        from rt_pipeline.study.figures import plot_run  # lazy (module docstring)

        figure = plot_run(run, Path(args.out) / f"{cfg.experiment.id}_simulate.png",
                          title=f"{cfg.experiment.id}: {cfg.experiment.title} ({o.estimator})",
                          thesis_rms_m=tuple(cfg.thesis.rms_m) if cfg.thesis else None)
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
def _finish_report(rec_path: Path, out_dir: Path, json_path: str | None, accept_degraded: bool,
                   extra: dict | None = None, prediction=None, lockstep_twin: ExperimentConfig | None = None,
                   host_logs: Sequence[Path] = (), memory=None, figures=None) -> int:
    """Analyse the recording (merged with ``host_logs``, the other hosts' own logs), print the report and its
    verdict, write the figure (and the JSON); the exit status is the verdict's (``study.verdict.EXIT_STATUS``;
    degraded is 0 with ``accept_degraded``). ``lockstep_twin``: also run this config in lockstep with the run's
    seed and print the real-time fidelity (``study.fidelity``), in the JSON as ``fidelity``. ``memory``: the
    run as its file reads back (``io.recorder.MemoryRecorder``), analysed instead of reading the file.
    ``figures``: a ``study.figures.FigureWorker`` started earlier, which draws the figure (else drawn here)."""
    # lazy (module docstring): the recording's reader and the figure
    from rt_pipeline.io.recorder import FRAME_TOPIC, merge_recordings, read_recording
    from rt_pipeline.study.analysis import analyse, report_text
    from rt_pipeline.study.figures import plot_recording

    try:
        rec = memory if memory is not None else read_recording(rec_path, skip=(FRAME_TOPIC,))  # no pixels needed
        rec = merge_recordings(rec, *(read_recording(p, skip=(FRAME_TOPIC,)) for p in host_logs))
        analysis = analyse(rec, prediction)
    except (OSError, ValueError, KeyError) as exc:
        raise UserError(f"{rec_path}: cannot analyse the recording: {exc}") from None
    print(report_text(analysis))
    figure = None
    if analysis.t_s.size:
        name = f"{analysis.experiment}_{analysis.mode}_seed{analysis.seed}.png"
        replaced = (out_dir / name).exists()
        figure = figures.plot(analysis, out_dir / name) if figures is not None else plot_recording(analysis,
                                                                                                     out_dir / name)
    print(f"recording: {rec_path}\nfigure: {figure if figure else 'none (no estimate to plot)'}"
          + (" (replaced the figure that was there)" if figure and replaced else ""))
    summary, extra = analysis.summary(), dict(extra or {})
    if lockstep_twin is not None:
        twin = out_dir / f"{analysis.experiment}_lockstep_seed{analysis.seed}.mcap"
        extra["fidelity"] = _fidelity(lockstep_twin, summary, twin)
    if json_path:
        _write_json(json_path, {**summary, **extra, "figure": str(figure) if figure else None})
    return _exit_status(analysis.verdict, accept_degraded)


def _fidelity(cfg: ExperimentConfig, realtime_summary: dict, recording: Path) -> dict:
    """The same config and seed in lockstep (recorded at ``recording``) beside a real-time run's summary: the
    fidelity figures (``study.fidelity``), printed."""
    from rt_pipeline.study.fidelity import compare_summaries, fidelity_text, lockstep_summary  # lazy

    fidelity = compare_summaries(realtime_summary, lockstep_summary(cfg, realtime_summary["seed"], recording))
    print(fidelity_text(fidelity))
    return fidelity


def _exit_status(verdict, accept_degraded: bool) -> int:
    """The verdict's exit status (``study.verdict.EXIT_STATUS``); 0 for a degraded run if it is accepted."""
    from rt_pipeline.study.verdict import DEGRADED  # lazy (module docstring)

    return 0 if verdict.status == DEGRADED and accept_degraded else verdict.exit_status


def _prediction(cfg: ExperimentConfig):
    """The run's convergence prediction, printed before it starts (None, with a line, where none can be made)."""
    from rt_pipeline.launch.closed_form import predict_convergence  # lazy (module docstring)

    try:
        prediction = predict_convergence(cfg)
    except EstimatorUnavailableError as exc:
        print(f"no convergence prediction: {exc}")
        return None
    print(prediction.text())
    if prediction.too_slow:
        print(f"warning: the depth is weakly observable on this motion: it is not predicted to come within 5 cm "
              f"by the end of the run ({cfg.experiment.duration_s:g} s); move the camera faster or run longer",
              file=sys.stderr)
    return prediction


def _resolved_kc(cfg: ExperimentConfig):
    """The config with the workstation's Kc (``camera.K_c_source``) and the choice, said in one line; a
    calibration run not yet cached is announced first (it takes seconds, once per camera and code)."""
    from rt_pipeline.study.kc import resolve_kc  # lazy (module docstring): the run's machinery

    cfg, kc = resolve_kc(cfg, announce=lambda line: print(line, flush=True))
    print(kc.text(), flush=True)
    return cfg, kc


def _live_view(address: str | None):
    """The Foxglove live view of ``--live HOST:PORT`` (None without it), its address said in one line."""
    if address is None:
        return None
    from rt_pipeline.io.live import LiveView, parse_address  # lazy (module docstring): foxglove-sdk

    live = LiveView(*parse_address(address))
    print(f"rtp run: live view at {live.url} (Foxglove: Open connection, Foxglove WebSocket): /tf, /estimate, "
          "/camera/image", file=sys.stderr, flush=True)
    return live


def cmd_run(args: argparse.Namespace) -> int:
    from rt_pipeline.experiment.tracking import check_tracker  # lazy (module docstring)

    cfg = _with_estimator(_with_duration(load_config(args.config), args.duration), args.estimator)
    if args.live is not None:
        if args.mode != "realtime":
            raise UserError("--live serves a real-time run (--mode realtime); a lockstep run's recording opens in "
                            "Foxglove as a file")
        from rt_pipeline.io.live import parse_address  # lazy (module docstring)

        parse_address(args.live)  # a bad address: one line before anything starts
    if args.listen or args.remote:
        if args.mode != "realtime":
            raise UserError("--listen and --remote are for a real-time run (--mode realtime)")
        from rt_pipeline.launch.realtime import with_remote_devices  # lazy (module docstring)

        cfg = with_remote_devices(cfg, args.listen, args.remote)
    if (reason := check_tracker(cfg)) is not None:
        raise UserError(f"{cfg.source}: {reason}")
    if args.mode != "lockstep":  # a real-time run has its cores' use measured: nothing else runs beside it
        return _run(args, cfg, None)
    from rt_pipeline.study.figures import FigureWorker  # lazy (module docstring)

    with FigureWorker() as figures:  # matplotlib's imports on another core while the run goes on
        return _run(args, cfg, figures)


def _run(args: argparse.Namespace, cfg: ExperimentConfig, figures) -> int:
    """``rtp run`` from the checked config on: Kc, the estimator, the run, the report (figure by ``figures``)."""
    cfg, kc = _resolved_kc(cfg)
    estimator = _build_estimator(cfg)  # its design is start-up, before the run's clock
    out_dir = Path(args.out)
    rec_path = out_dir / f"{cfg.experiment.id}_{args.mode}_seed{args.seed}.mcap"
    prediction = _prediction(cfg)
    if args.mode == "lockstep":
        from rt_pipeline.launch.lockstep import prepare_lockstep, run_lockstep  # lazy (module docstring)

        prepare_lockstep(cfg)  # imports and compiled kernels are start-up too
        started = time.perf_counter()
        print(f"{cfg.experiment.id}: lockstep run ({cfg.experiment.duration_s:g} s on a simulated clock), "
              f"estimator: {cfg.observer.estimator}", flush=True)
        memory = run_lockstep(cfg, seed=args.seed, recording=rec_path, estimator=estimator, kc=kc.to_dict(),
                              in_memory=True).recording  # the report from it: the file is not read back
    else:
        from rt_pipeline.launch.realtime import run_realtime  # lazy (module docstring)

        _check_camera_source(cfg)
        live = _live_view(args.live)
        started = time.perf_counter()
        try:
            run_realtime(cfg, seed=args.seed, recording=rec_path, status=not args.quiet, kc=kc.to_dict(), live=live)
        except LaunchError as exc:
            print(f"rtp run: {exc}", file=sys.stderr)
            if rec_path.exists():
                print(f"rtp run: the recording so far is kept: {rec_path}", file=sys.stderr)
            return EXIT_FAILED
        finally:
            if live is not None:
                live.close()
    elapsed = time.perf_counter() - started
    print(f"run took {elapsed:.1f} s")
    twin = cfg if args.compare_lockstep and args.mode == "realtime" else None
    return _finish_report(rec_path, out_dir, args.json, args.accept_degraded, {"wall_time_s": elapsed}, prediction,
                          twin, memory=memory if args.mode == "lockstep" else None, figures=figures)


def cmd_node(args: argparse.Namespace) -> int:
    from rt_pipeline.launch.node import run_node  # lazy (module docstring): zenoh

    try:
        return run_node(args.role, tuple(args.connect), Path(args.out), args.config, args.seed, args.zenoh_config,
                        args.serial, args.control_key, args.timeout)
    except LaunchError as exc:
        print(f"rtp node: {exc}", file=sys.stderr)
        return EXIT_FAILED


def _check_camera_source(cfg) -> None:
    """A camera source other than the bus is opened and checked (size, time stamps) before anything starts, so
    a wrong one is one line and exit 2 rather than a workstation that fails at start."""
    if cfg.camera.source_url.startswith("zenoh:"):
        return
    from rt_pipeline.nodes.inputs import open_camera_source  # lazy (module docstring): OpenCV

    source, _, _ = open_camera_source(cfg)
    source.close()


def cmd_report(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else Path(args.log).parent
    return _finish_report(Path(args.log), out, args.json, args.accept_degraded,
                          host_logs=[Path(p) for p in args.host_logs])


def cmd_replay(args: argparse.Namespace) -> int:
    from rt_pipeline.io.recorder import FRAME_TOPIC  # lazy (module docstring): the recording's reader
    from rt_pipeline.study.replay import replay  # lazy (module docstring): the workstation

    if args.beta is not None and args.estimator not in ("recorded", "lmi", "scheduled"):
        raise UserError(f"--beta shapes a design: it needs --estimator lmi or scheduled, not {args.estimator}")
    rec = _recording(args.log, skip=(FRAME_TOPIC,) if args.frames else ())  # --frames: not the recorded pixels
    if rec.truncated:
        print(f"{args.log}: {rec.truncated}; replaying what precedes the cut", flush=True)
    result = replay(rec, estimator=args.estimator, beta=args.beta, frames_url=args.frames)
    same = result.identical_to_recorded
    print(f"{args.log}: replayed {len(result.estimates)} frames"
          f"{f' from {args.frames}' if args.frames else ''} with estimator {result.estimator} "
          f"({result.gains}); " + ("estimates identical to the recorded ones" if same else
                                   f"largest difference from the recorded estimates {result.max_difference_m:.3g} m"))
    if args.json:
        _write_json(args.json, {"frames": len(result.estimates), "identical": same,
                                "max_difference_m": result.max_difference_m, "estimator": result.estimator,
                                "gains": result.gains})
    return 0


def cmd_frames(args: argparse.Namespace) -> int:
    # lazy (module docstring): rich, OpenCV and the recording's reader
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    # lazy (module docstring): the recording's reader, OpenCV
    from rt_pipeline.io.frames import FolderWriter
    from rt_pipeline.io.recorder import FRAME_TOPIC
    from rt_pipeline.study.replay import export_frames, run_t0_ns

    rec = _recording(args.log)
    if rec.truncated:
        print(f"{args.log}: {rec.truncated}; exporting the frames that precede the cut", flush=True)
    run_t0_ns(rec)  # RecordingError now, before anything is written, when the run's t0 is not known
    out = _output_dir(args.out)
    writer = FolderWriter(out)  # refused (one line) before the bar starts when it holds images already
    total = len(rec.topics.get(FRAME_TOPIC, []))
    with Progress(TextColumn("frames"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=Console(stderr=True)) as progress:
        task = progress.add_task("frames", total=total)
        count = export_frames(rec, writer, on_frame=lambda: progress.advance(task))
    print(f"{args.log}: {count} frames as lossless PNG files in {out}, with timestamps.csv (t_ns: exposure "
          f"mid-time since the run's start); replay them: rtp replay {args.log} --frames folder:{out}")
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
              "zero so the target stays in view; the depth is unobservable around each reversal of the camera's "
              "velocity, so this run's RMS is no match for the thesis's tables (its fidelity to lockstep is)",
              flush=True)
    else:
        cfg = _with_duration(cfg, args.duration)
    one_host = cfg
    if args.listen or args.remote:
        from rt_pipeline.launch.realtime import with_remote_devices  # lazy (module docstring)

        cfg = with_remote_devices(cfg, args.listen, args.remote)
    cfg, kc = _resolved_kc(cfg)
    one_host = dataclasses.replace(one_host, camera=cfg.camera)  # the lockstep twin: every device here
    out_dir = Path(args.out)
    print(f"{cfg.experiment.id}: real-time pipeline for {cfg.experiment.duration_s:g} s with side baselines",
          flush=True)
    try:
        result = run_bench(cfg, out_dir, seed=args.seed, status=not args.quiet, kc=kc.to_dict())
    except LaunchError as exc:
        print(f"rtp bench: {exc}", file=sys.stderr)
        return EXIT_FAILED
    print_table(result.report)
    figure = plot(result, Path(args.plot) if args.plot else out_dir / f"{cfg.experiment.id}_bench.png")
    print(f"figure: {figure}")
    analysis = _recording_analysis(Path(result.report["recording"]))
    fidelity = _fidelity(one_host, analysis.summary(),
                         out_dir / f"{cfg.experiment.id}_bench_lockstep_seed{args.seed}.mcap")
    verdict = analysis.verdict
    print(verdict.text())
    if args.json:
        _write_json(args.json, {**result.report, **verdict.to_dict(), "fidelity": fidelity, "figure": str(figure),
                                "run": analysis.summary()})
        print(f"json: {args.json}")
    return _exit_status(verdict, args.accept_degraded)


def cmd_doctor(args: argparse.Namespace) -> int:
    from rt_pipeline.launch.doctor import diagnose, print_diagnosis  # lazy (module docstring)

    cfg = load_config(args.config)
    print(f"probing this host for {args.seconds:g} s per loop probe (SCHED_FIFO {cfg.realtime.fifo_priority}, "
          f"PM QoS {cfg.realtime.cpu_latency_us} us, from {cfg.source})", flush=True)
    diagnosis = diagnose(args.seconds, cfg.realtime.fifo_priority, cfg.realtime.cpu_latency_us)
    print_diagnosis(diagnosis)
    if args.json:
        _write_json(args.json, diagnosis.to_dict())
        print(f"json: {args.json}")
    return {"ready": 0, "usable": 3}.get(diagnosis.verdict, EXIT_FAILED)


def _recording_analysis(path: Path):
    """The analysis of a recorded run (its verdict: ``study.verdict``), as ``rtp report`` gives it."""
    # lazy (module docstring): the recording's reader and the analysis
    from rt_pipeline.io.recorder import FRAME_TOPIC, read_recording
    from rt_pipeline.study.analysis import analyse

    return analyse(read_recording(path, skip=(FRAME_TOPIC,)))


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
    """Write a markdown summary, print it and where it is; exit status 0 (``UserError`` when it cannot be
    written)."""
    _write_text(path, text + "\n")
    print(text)
    print(f"summary: {path}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from rt_pipeline.study.reproduce import reproduce  # lazy (module docstring)

    out = Path(args.out)
    estimators = _names_of(args.estimators, ESTIMATORS, "--estimators", "estimator")
    text = reproduce(_sets(args.sets), args.seeds, estimators, out, args.mode, args.duration,
                     progress=not args.quiet, keep_recordings=args.keep_recordings, jobs=args.jobs)
    return _print_summary(text, out / "summary.md")


def cmd_compare(args: argparse.Namespace) -> int:
    from rt_pipeline.study.compare import compare  # lazy (module docstring)

    out = Path(args.out)
    estimators = _names_of(args.estimators, ESTIMATORS, "--estimators", "estimator")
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
    p.add_argument("--beta", type=_beta, default=None, help="beta of Eq. 3-23 (default: config)")
    p.add_argument("--uub", action="store_true", help="UUB variant, X11 + I (Theorem 3.2)")
    p.add_argument("--json", metavar="PATH", type=_out_file, help="write the design as JSON")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("calibrate", help="least-squares Kc (Eq. 2-15) from a CSV of correspondences or a recording",
                       description=_CALIBRATE_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("csv", nargs="?", default=None, metavar="CSV",
                   help="correspondences: columns m1, m2 (X/Z, Y/Z of the target in the camera frame, from the known "
                        "geometry) and u, v (the tracked pixel); extra columns ignored (no default: give CSV or "
                        "--from-recording)")
    p.add_argument("--from-recording", metavar="LOG", default=None,
                   help="build the correspondences from an MCAP recording of `rtp run` instead of a CSV (default: "
                        "none)")
    p.add_argument("--points", choices=("encoders", "truth"), default=None,
                   help="with --from-recording, where m1, m2 come from: encoders (default), the measured robot "
                        "states rtp/puma/state and rtp/two_link/state, what the lab can compute; truth, the "
                        "emulator's ground truth rtp/puma/truth and rtp/two_link/truth")
    p.add_argument("--write-csv", metavar="OUT.csv", type=_out_file, default=None,
                   help="with --from-recording, also write the correspondences as a CSV that `rtp calibrate CSV` "
                        "reads (columns m1, m2, u, v, frame, t_s; default: none written)")
    p.add_argument("--json", metavar="PATH", type=_out_file,
                   help="write the result as JSON (default: none written)")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("simulate", help="run an estimator on closed-form camera and target motion")
    p.add_argument("config", nargs="?", default=None, help=config_help)
    p.add_argument("--estimator", choices=ESTIMATORS, default=None, help=estimator_help)
    p.add_argument("--a", choices=("thesis", "nominal"), default=None,
                   help="the LMI design's A (implies --estimator lmi)")
    p.add_argument("--beta", type=_beta, default=None,
                   help="beta of Eq. 3-23 (implies --estimator lmi unless scheduled is named)")
    p.add_argument("--seed", type=_seed, default=0, help="pixel-noise seed (default 0)")
    p.add_argument("--noise-px", type=_noise_px, default=None, help="pixel noise (default: config)")
    p.add_argument("--ideal", action="store_true", help="measure the exact state instead of noisy pixels")
    p.add_argument("--duration", type=_duration, default=None, help="seconds (default: config)")
    p.add_argument("--out", metavar="DIR", type=_out_dir, default=None, help="write a figure into DIR")
    p.add_argument("--no-plot", action="store_true", help="no figure even with --out")
    p.add_argument("--json", metavar="PATH", type=_out_file, help="write the result as JSON")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("run", help="run the emulated lab and the workstation, record, report")
    p.add_argument("config", nargs="?", default=None, help=config_help)
    p.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime",
                   help="realtime (default): one process per lab computer; lockstep: one process, simulated clock")
    p.add_argument("--estimator", choices=ESTIMATORS, default=None, help=estimator_help)
    p.add_argument("--duration", type=_duration, default=None, help="seconds (default: config)")
    p.add_argument("--seed", type=_seed, default=0, help="the run's seed (default 0)")
    p.add_argument("--out", metavar="DIR", type=_out_dir, default="out", help="recording, figure (default: out)")
    p.add_argument("--json", metavar="PATH", type=_out_file, help="write the report as JSON")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument("--accept-degraded", action="store_true", help=ACCEPT_HELP)
    p.add_argument("--compare-lockstep", action="store_true",
                   help="after a real-time run, run the same config and seed in lockstep and print the sent-velocity "
                        "error and RMS per axis side by side (real-time fidelity)")
    _host_options(p, "the run waits for them (needs a secured bus.security)")
    p.add_argument("--live", metavar="HOST:PORT", nargs="?", const="127.0.0.1:8765", default=None,
                   help="serve the running experiment to Foxglove over its WebSocket protocol (default address "
                        "127.0.0.1:8765; port 0: any free one); a real-time run only")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("node", help="one emulated device on this host, joining a run hosted elsewhere "
                       "(rtp run --listen ... --remote ...)")
    p.add_argument("role", choices=("puma", "two_link", "camera"), help="the device to run here")
    p.add_argument("config", nargs="?", default=None,
                   help="a config of its own (default: the run's, as its launcher puts it on the bus)")
    p.add_argument("--connect", metavar="ENDPOINT", type=_endpoint, action="append", required=True,
                   help="the run's hub, e.g. tcp/192.0.2.1:7447")
    p.add_argument("--zenoh-config", metavar="FILE", type=_existing_file, default=None,
                   help="the role's file of the run's secured bus: RUN_DIR/security/ROLE.json5 copied from the run's "
                        "host, or a folder's (docs/SECURITY.md)")
    p.add_argument("--serial", metavar="URL", default=None, help="the PUMA's end of the velocity link (puma only)")
    p.add_argument("--control-key", metavar="FILE", type=_existing_file, default=None,
                   help="the run's control key (RUN_DIR/control.key; default: none, the device takes commands from "
                        "the run's launcher, which alone may put them on a secured bus)")
    p.add_argument("--seed", type=_seed, default=0, help="with CONFIG: the run's seed (default 0)")
    p.add_argument("--out", metavar="DIR", type=_out_dir, default="out/node",
                   help="where the run's config is written (default: out/node)")
    p.add_argument("--timeout", type=_duration, default=60.0,
                   help="seconds to wait for the run's config (default 60)")
    p.set_defaults(func=cmd_node)

    p = sub.add_parser("bench", help="latency of every stage of the real-time pipeline, beside bare baselines")
    p.add_argument("config", nargs="?", default=None, help=config_help)
    p.add_argument("--duration", type=_duration, default=None, help="seconds (default: config)")
    p.add_argument("--seed", type=_seed, default=0, help="the run's seed (default 0)")
    p.add_argument("--out", metavar="DIR", type=_out_dir, default="out/bench", help="(default: out/bench)")
    p.add_argument("--json", metavar="PATH", type=_out_file, help="write the report as JSON")
    p.add_argument("--plot", metavar="PATH", type=_out_file,
                   help="PNG of the latency distributions (default: in --out)")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument("--accept-degraded", action="store_true", help=ACCEPT_HELP)
    _host_options(p, "their stages are aligned by their nodes' clock offsets")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("doctor", help="check this host for real-time runs: steal, idle states, PM QoS, "
                       "SCHED_FIFO, RT throttling and a bare 1 kHz loop probe; exit 0 ready, 3 usable, 1 not ready")
    p.add_argument("config", nargs="?", default=None, help=config_help + " (its realtime section is probed)")
    p.add_argument("--seconds", type=_duration, default=10.0, help="length of each loop probe (default 10)")
    p.add_argument("--json", metavar="PATH", type=_out_file, help="write the checks and probes as JSON")
    p.set_defaults(func=cmd_doctor)

    p = sub.add_parser("soak", help="the real-time pipeline under seeded random faults; checks the books")
    p.add_argument("config", nargs="?", default=None, help=config_help)
    p.add_argument("--duration", type=_duration, default=60.0, help="seconds (default 60)")
    p.add_argument("--seed", type=_seed, default=0, help="the faults' seed (default 0)")
    p.add_argument("--out", metavar="DIR", type=_out_dir, default="out/soak", help="(default: out/soak)")
    p.add_argument("--json", metavar="PATH", type=_out_file, help="write the report as JSON")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.set_defaults(func=cmd_soak)

    p = sub.add_parser("report", help="the report of a recorded run")
    p.add_argument("log", help="an MCAP recording of `rtp run`")
    p.add_argument("host_logs", nargs="*", metavar="HOST_LOG",
                   help="the logs `rtp node` wrote on the run's other hosts (their devices' 1 kHz state), merged in")
    p.add_argument("--out", metavar="DIR", type=_out_dir, default=None,
                   help="where the figure goes (default: beside the log)")
    p.add_argument("--json", metavar="PATH", type=_out_file, help="write the report as JSON")
    p.add_argument("--accept-degraded", action="store_true", help=ACCEPT_HELP)
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("replay", help="re-run the workstation stages on a recording")
    p.add_argument("log", help="an MCAP recording of `rtp run`")
    p.add_argument("--estimator", choices=("recorded", *ESTIMATORS), default="recorded",
                   help="recorded (default): the one the run used; or another on the same measurements")
    p.add_argument("--beta", type=_beta, default=None,
                   help="beta of Eq. 3-23 (with the recorded estimator: the lmi design at this beta)")
    p.add_argument("--frames", metavar="URL", default=None,
                   help="take the frames from this footage (folder:DIR, opencv:FILE) instead of the recording, "
                        "placed on the run's clock by the recorded camera.source_pacing")
    p.add_argument("--json", metavar="PATH", type=_out_file, help="write the result as JSON")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("frames", help="export a recording's camera frames as PNG files and a timestamps.csv")
    p.add_argument("log", help="an MCAP recording of `rtp run`")
    p.add_argument("--out", metavar="DIR", type=_out_dir, required=True,
                   help="the folder (empty of images) for frame_NNNNNN.png and timestamps.csv (file, t_ns, seq)")
    p.set_defaults(func=cmd_frames)

    p = sub.add_parser("reproduce", help="the thesis's seven sets over several seeds, beside Tables 5-1 to 5-4")
    p.add_argument("--estimators", default="lmi,thesis",
                   help="comma-separated, each analysed on every run beside the default estimator, which is always "
                        "there: the summary's headline; the run's workstation runs the first that can be built, the "
                        "others run on its measurements (default: lmi,thesis, the designed and the printed gains)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep", help="(default: lockstep)")
    p.add_argument("--seeds", type=_seed_count, default=5, help="seeds per set: 0, 1, ... (default 5)")
    p.add_argument("--sets", default=None, help="comma-separated set names (default: all seven)")
    p.add_argument("--duration", type=_duration, default=None, help="seconds per run (default: the set's)")
    p.add_argument("--out", metavar="DIR", type=_out_dir, default="out/reproduce", help="(default: out/reproduce)")
    p.add_argument("--keep-recordings", action="store_true",
                   help="keep every run's MCAP (about 80 MB each; one per set and seed, named by the estimator its "
                        "workstation ran)")
    p.add_argument("--jobs", type=_job_count, default=None,
                   help="lockstep runs at a time (default: one per core; real-time runs go one at a time)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("compare", help="every estimator on the same lockstep recordings, beside the thesis")
    p.add_argument("--estimators", default=",".join(ESTIMATORS),
                   help=f"comma-separated (default: all: {','.join(ESTIMATORS)})")
    p.add_argument("--seeds", type=_seed_count, default=5, help="judged seeds per set, from 100 (default 5)")
    p.add_argument("--sets", default=None, help="comma-separated set names (default: all seven)")
    p.add_argument("--duration", type=_duration, default=None, help="seconds per run (default: the set's)")
    p.add_argument("--kc", choices=("reestimated", "calibrated"), default="reestimated",
                   help="the Kc every estimator uses; reestimated (default): by Eq. 2-15 from a calibration run of "
                        "exp1_set1, for every set, as the thesis did; calibrated: the configured one")
    p.add_argument("--out", metavar="DIR", type=_out_dir, default="out/compare", help="(default: out/compare)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("list", help="list the experiment configs")
    p.set_defaults(func=cmd_list)
    return parser


def _number(text: str, minimum: float, strict: bool, maximum: float = math.inf) -> float:
    """A finite number above ``minimum`` (or at it, unless ``strict``) and at most ``maximum``."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value < minimum or (strict and value == minimum) or value > maximum:
        bound = f"> {minimum:g}" if strict else f">= {minimum:g}"
        top = f" and <= {maximum:g}" if math.isfinite(maximum) else ""
        raise argparse.ArgumentTypeError(f"must be a finite number {bound}{top}, got {text!r}")
    return value


def _positive_float(text: str) -> float:
    return _number(text, 0.0, strict=True)


def _nonnegative_float(text: str) -> float:
    return _number(text, 0.0, strict=False)


def _config_range(dotted: str) -> tuple[float, float, bool]:
    """(lo, hi, lo_open) of a config key, so that an option and the key it sets accept the same numbers."""
    section, name = dotted.split(".")
    meta = next(f.metadata for f in dataclasses.fields(SECTIONS[section]) if f.name == name)
    return meta["lo"], meta["hi"], meta["lo_open"]


def _duration(text: str) -> float:
    """--duration: seconds in the range of experiment.duration_s."""
    lo, hi, lo_open = _config_range("experiment.duration_s")
    return _number(text, lo, lo_open, hi)


def _beta(text: str) -> float:
    """--beta: a positive number within the range of observer.beta."""
    return _number(text, 0.0, True, _config_range("observer.beta")[1])


def _noise_px(text: str) -> float:
    """--noise-px: the pixel noise a closed-form run adds, from 0 (none) to the top of camera.pixel_noise_px."""
    return _number(text, 0.0, False, _config_range("camera.pixel_noise_px")[1])


def _integer(text: str, lo: int, hi: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not lo <= value <= hi:
        raise argparse.ArgumentTypeError(f"must be an integer from {lo} to {hi}, got {text!r}")
    return value


def _host_options(p: argparse.ArgumentParser, remote_note: str) -> None:
    """--listen and --remote: a run hosted here whose devices run elsewhere (rtp node)."""
    p.add_argument("--listen", metavar="ENDPOINT", type=_endpoint, default=None,
                   help="the bus hub on this host's address, for devices on other hosts, e.g. tcp/192.0.2.1:7447 "
                        "(default: bus.hub, loopback)")
    p.add_argument("--remote", metavar="DEVICES", type=_device_names, default=(),
                   help="devices that run on other hosts (rtp node) and join through --listen, e.g. puma,two_link; "
                        f"{remote_note} (default: none)")


def _endpoint(text: str) -> str:
    """--listen, --connect: a zenoh TCP endpoint tcp/HOST:PORT."""
    host, _, port = text.removeprefix("tcp/").rpartition(":")
    if not text.startswith("tcp/") or not host or not port.isdigit() or int(port) > 65535:
        raise argparse.ArgumentTypeError(f"expected a zenoh endpoint tcp/HOST:PORT, e.g. tcp/192.0.2.1:7447, "
                                         f"got {text!r}")
    return text


def _device_names(text: str) -> tuple[str, ...]:
    """--remote: comma-separated devices of the lab."""
    try:
        return _names_of(text, ("puma", "two_link", "camera"), "--remote", "device")
    except UserError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _existing_file(text: str) -> str:
    if not Path(text).is_file():
        raise argparse.ArgumentTypeError(f"no file {text!r}")
    return text


def _seed(text: str) -> int:
    """--seed: 0 to MAX_SEED."""
    return _integer(text, 0, MAX_SEED)


def _job_count(text: str) -> int:
    """--jobs: 1 to 64 processes."""
    return _integer(text, 1, 64)


def _seed_count(text: str) -> int:
    """--seeds: 1 to MAX_SEEDS."""
    return _integer(text, 1, MAX_SEEDS)


def _out_dir(text: str) -> str:
    """--out DIR: a folder that exists or can be made, in which a file can be made (checked, nothing made)."""
    try:
        if not text or (Path(text).exists() and not Path(text).is_dir()):
            raise argparse.ArgumentTypeError(f"{text!r} exists and is not a folder" if text else "expected a folder")
    except (OSError, ValueError) as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {getattr(exc, 'strerror', None) or exc}") from None
    problem = _folder_problem(Path(text))
    if problem:
        raise argparse.ArgumentTypeError(f"{text}: {problem}")
    return text


def _out_file(text: str) -> str:
    """--json PATH, --plot PATH: not a folder, and (unless it is a device such as /dev/stdout) in a folder that
    exists or can be made, in which a file can be made (checked, nothing made)."""
    path = Path(text)
    try:
        if not text or path.is_dir():
            raise argparse.ArgumentTypeError(f"{text!r} is a folder, not a file" if text else "expected a file name")
        if path.exists() and not path.is_file():
            return text  # a device or a pipe: written as it is
    except (OSError, ValueError) as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {getattr(exc, 'strerror', None) or exc}") from None
    problem = _folder_problem(path.parent)
    if problem:
        raise argparse.ArgumentTypeError(f"{text}: {problem}")
    return text


def _one_line(text: str) -> str:
    """``text`` with its control characters escaped (a file's bytes quoted in a message stay on its line)."""
    return text if text.isprintable() else text.encode("unicode_escape").decode("ascii")


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``rtp`` with ``argv`` (default: the command line); the exit status is returned, not raised (a bad
    command line too: one line on stderr, EXIT_USAGE)."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse: --help, or a bad command line (its one line is printed)
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    try:
        return int(args.func(args))
    except UserError as exc:
        print(f"rtp {args.command}: error: {_one_line(str(exc))}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:  # a disk full or read-only, no permission: the user's to mend, so one line
        if exc.errno not in USER_ERRNOS or isinstance(exc, BrokenPipeError):
            raise
        where = f": {exc.filename}" if exc.filename else ""
        print(f"rtp {args.command}: error: {_one_line(f'{exc.strerror or exc}{where}')}", file=sys.stderr)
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
