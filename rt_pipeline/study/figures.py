"""Figures (matplotlib, written to PNG files): a run in the style of the thesis's Figs. 5-5 to 5-8, and the
estimators' errors on one set.

matplotlib is imported inside the figure functions: it costs about a second to import, and most commands that
import this module (a report without a figure, a test) draw nothing. A command that knows it will draw a run's
figure can start a ``FigureWorker`` first: a process of its own that imports matplotlib on another core while
the run goes on, and draws there.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from rt_pipeline.launch.closed_form import SyntheticRun
    from rt_pipeline.study.analysis import RunAnalysis


def _pyplot():
    import matplotlib  # here, not at the top: see the module docstring

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the backend is chosen

    return plt


#: a trace's samples further apart than this many times its median spacing are a gap: left open, not bridged
GAP_FACTOR = 2.5
#: one colour and line style per estimator, the same in every figure
ESTIMATOR_STYLE = {"thesis": ("#1f77b4", "-"), "lmi": ("#ff7f0e", "--"), "scheduled": ("#2ca02c", "-."),
                   "riccati": ("#d62728", "-"), "ekf": ("#7f3fbf", ":")}


def with_gaps(t: np.ndarray, y: np.ndarray, factor: float = GAP_FACTOR) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) with a NaN row in every gap longer than ``factor`` times the median spacing, so that a line
    plot leaves a serial outage or lost frames open instead of drawing straight across them."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.size < 3:
        return t, y
    dt = np.diff(t)
    gaps = np.flatnonzero(dt > factor * np.median(dt))
    if not gaps.size:
        return t, y
    t_out = np.insert(t, gaps + 1, t[gaps] + dt[gaps] / 2)
    y_out = np.insert(y, gaps + 1, np.nan, axis=0)
    return t_out, y_out


def _thesis_figure(t_u: np.ndarray, u: np.ndarray, t: np.ndarray, error: np.ndarray, truth: np.ndarray,
                   estimate: np.ndarray, settle_s: float, title: str, path: Path,
                   rms_m: np.ndarray | None = None, thesis_rms_m: tuple | None = None,
                   marked: np.ndarray | None = None) -> Path:
    """Camera angular and linear velocity (u: n x 6 at t_u), actual (dashed) and estimated (solid) x, y, z, and
    the estimation error, at times t (s from the first frame). Every panel starts at t = 0; gaps in a trace stay
    open (``with_gaps``); the settle time is marked and labelled, the error after it is drawn again in mm in an
    inset beside the run's RMS and the thesis's; frames where ``marked`` (held or stale) are dotted on the
    position panels."""
    plt = _pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t_end = float(max(t[-1] if t.size else 0.0, settle_s))
    keep = t_u >= 0.0
    tu, uu = with_gaps(t_u[keep], u[keep])
    te, ee = with_gaps(t, error)
    _, tr = with_gaps(t, truth)
    _, es = with_gaps(t, estimate)
    fig, axes = plt.subplots(3, 2, figsize=(11, 8.5), sharex=True, constrained_layout=True)
    for i, name in enumerate(("wx", "wy", "wz")):
        axes[0, 0].plot(tu, uu[:, 3 + i], label=name)
    axes[0, 0].set_ylabel("angular velocity (rad/s)")
    for i, name in enumerate(("vcx", "vcy", "vcz")):
        axes[1, 0].plot(tu, uu[:, i], label=name)
    axes[1, 0].set_ylabel("linear velocity (m/s)")
    err = axes[2, 0]
    for i, name in enumerate(("ex", "ey", "ez")):
        err.plot(te, ee[:, i], label=name)
    err.set_ylabel("position error (m)")
    err.set_xlabel("time (s)")
    for ax in axes.flat:
        ax.axvline(settle_s, color="0.45", lw=0.8, ls=":")
    err.axvline(settle_s, color="0.45", lw=0.8, ls=":", label=f"settle time ({settle_s:g} s)")
    for ax in axes[:2, 0]:
        ax.legend(loc="best", fontsize=8)
    err.legend(loc="lower right", bbox_to_anchor=(1.0, 0.2), ncol=4, fontsize=7, handlelength=1.5,
               columnspacing=1.0)
    _error_inset(err, te, ee, settle_s, t_end, rms_m, thesis_rms_m)
    for i, name in enumerate(("x (m)", "y (m)", "z (m)")):
        ax = axes[i, 1]
        ax.plot(te, tr[:, i], "k--", lw=1.2, label="actual")
        ax.plot(te, es[:, i], "C0-", lw=1.2, label="estimated")
        if marked is not None and np.any(marked):
            ax.plot(t[marked], estimate[marked, i], "o", ms=3, color="C3", label="held or stale frame")
        ax.set_ylabel(name)
    axes[0, 1].legend(loc="best", fontsize=8)
    axes[2, 1].set_xlabel("time (s)")
    axes[0, 0].set_xlim(0.0, t_end)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _error_inset(ax, t: np.ndarray, error: np.ndarray, settle_s: float, t_end: float,
                 rms_m: np.ndarray | None, thesis_rms_m: tuple | None) -> None:
    """The error after the settle time in mm (the start's tens of cm set the panel's scale and hide it), with
    the run's RMS per axis and the thesis's."""
    after = t >= settle_s
    if not np.any(after & np.all(np.isfinite(error), axis=1)):
        return
    inset = ax.inset_axes([0.34, 0.5, 0.64, 0.47])
    for i in range(3):
        inset.plot(t[after], 1e3 * error[after, i], lw=0.9, color=f"C{i}")
    inset.axhline(0.0, color="0.6", lw=0.6)
    lo, hi = inset.get_ylim()
    inset.set_ylim(lo, hi + 0.5 * (hi - lo))  # headroom for the text over the traces
    inset.set_xlim(settle_s, t_end)
    inset.tick_params(labelsize=7)
    lines = ["error after the settle time (mm)"]
    if rms_m is not None:
        lines.append("RMS x / y / z: " + " / ".join(f"{1e3 * v:.1f}" for v in rms_m)
                     + (" (thesis " + " / ".join(f"{1e3 * v:.1f}" for v in thesis_rms_m) + ")" if thesis_rms_m
                        else ""))
    inset.text(0.02, 0.97, "\n".join(lines), transform=inset.transAxes, va="top", fontsize=7,
               bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})


def plot_run(run: SyntheticRun, path: Path, title: str = "", thesis_rms_m: tuple | None = None) -> Path:
    """A closed-form run (``rtp simulate``) as Figs. 5-5 to 5-8 show a run."""
    return _thesis_figure(run.t, run.u, run.t, run.error, run.r_true, run.r_hat, run.settle_s, title, path,
                          rms_m=run.rms_m, thesis_rms_m=thesis_rms_m)


def plot_recording(analysis: RunAnalysis, path: Path) -> Path:
    """A recorded run as Figs. 5-5 to 5-8 show one: the velocities as received, the estimates the workstation
    published (frames without a valid estimate left out), held or stale frames marked."""
    from rt_pipeline.wire.messages import Estimate  # the flag bits (wire: no I/O)

    a = analysis
    valid = a.valid[:, None]
    marked = (a.flags & (Estimate.FLAG_HELD | Estimate.FLAG_VELOCITY_STALE)) != 0
    return _thesis_figure(a.velocity_t_s, a.velocity_received, a.t_s, np.where(valid, a.error, np.nan), a.truth,
                          np.where(valid, a.estimate, np.nan), a.settle_s, f"{a.experiment} ({a.mode}, seed {a.seed})",
                          path, rms_m=a.rms_m, thesis_rms_m=a.thesis_rms_m, marked=marked & a.valid)


class FigureWorker:
    """``plot_recording`` in a process of its own (spawned, one worker), started ahead of the run so that its
    imports overlap the run on another core. ``plot`` waits for the figure; where the worker cannot draw (it
    died, or the host cannot start it) the figure is drawn here instead. ``close()`` ends the worker."""

    def __init__(self) -> None:
        # here, not at the top: only a command that draws a run's figure starts a worker
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self._pool: ProcessPoolExecutor | None = None
        try:
            self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
            self._warm = self._pool.submit(_pyplot_ready)  # starts the worker and its imports now
        except OSError:
            self._pool = None

    def plot(self, analysis: RunAnalysis, path: Path) -> Path:
        from concurrent.futures.process import BrokenProcessPool  # with the pool's own (see __init__)

        if self._pool is not None:
            try:
                return self._pool.submit(plot_recording, analysis, Path(path)).result()
            except (BrokenProcessPool, OSError):
                pass
        return plot_recording(analysis, path)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> FigureWorker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _pyplot_ready() -> bool:
    """The worker's start: matplotlib, what a run's analysis unpickles into, and one small figure drawn (fonts
    and the Agg renderer loaded), so that the run's figure pays for none of them."""
    import io  # the worker's start only

    import rt_pipeline.study.analysis  # noqa: F401  (RunAnalysis and what it holds: the worker unpickles it)

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0.0, 1.0], [0.0, 1.0], label="x")
    ax.legend()
    ax.set_title("warm-up")
    fig.savefig(io.BytesIO(), format="png", dpi=30)
    plt.close(fig)
    return True


def plot_estimators(name: str, curves: dict[str, tuple[np.ndarray, np.ndarray]], path: Path, seed: int) -> Path:
    """|estimate - truth| of each estimator on one set (curves: estimator -> (t, |e|)), log scale, with the
    5 cm and 2 cm levels labelled; each estimator in its own colour and line style (``ESTIMATOR_STYLE``)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for k, (est, (t, e)) in enumerate(curves.items()):
        colour, style = ESTIMATOR_STYLE.get(est, (f"C{k}", "-"))
        tg, eg = with_gaps(t, e)
        ax.semilogy(tg, eg, label=est, lw=1.3, color=colour, ls=style)
    for level, text in ((0.05, "5 cm"), (0.02, "2 cm")):
        ax.axhline(level, color="grey", lw=0.7, ls="--")
        ax.annotate(text, (1.0, level), xycoords=("axes fraction", "data"), xytext=(3, 0),
                    textcoords="offset points", va="center", fontsize=8, color="0.3")
    ax.set_xlim(left=0.0)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|estimate - truth| (m)")
    ax.set_title(f"{name}: estimation error, seed {seed}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
