"""Figures (matplotlib, written to PNG files): a run in the style of the thesis's Figs. 5-5 to 5-8, and the
estimators' errors on one set.

matplotlib is imported inside the figure functions: it costs about a second to import, and most commands that
import this module (a report without a figure, a test) draw nothing.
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


def _thesis_figure(t_u: np.ndarray, u: np.ndarray, t: np.ndarray, error: np.ndarray, truth: np.ndarray,
                   estimate: np.ndarray, settle_s: float, title: str, path: Path) -> Path:
    """Camera angular and linear velocity (u: n x 6 at t_u), actual (dashed) and estimated (solid) x, y, z, and
    the estimation error, at times t (s)."""
    plt = _pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(3, 2, figsize=(11, 8.5), sharex=True, constrained_layout=True)
    for i, name in enumerate(("wx", "wy", "wz")):
        axes[0, 0].plot(t_u, u[:, 3 + i], label=name)
    axes[0, 0].set_ylabel("angular velocity (rad/s)")
    for i, name in enumerate(("vcx", "vcy", "vcz")):
        axes[1, 0].plot(t_u, u[:, i], label=name)
    axes[1, 0].set_ylabel("linear velocity (m/s)")
    for i, name in enumerate(("ex", "ey", "ez")):
        axes[2, 0].plot(t, error[:, i], label=name)
    axes[2, 0].axvline(settle_s, color="0.6", lw=0.8, ls=":")
    axes[2, 0].set_ylabel("position error (m)")
    axes[2, 0].set_xlabel("time (s)")
    for ax in axes[:, 0]:
        ax.legend(loc="best", fontsize=8)
    for i, name in enumerate(("x (m)", "y (m)", "z (m)")):
        ax = axes[i, 1]
        ax.plot(t, truth[:, i], "k--", lw=1.2, label="actual")
        ax.plot(t, estimate[:, i], "C0-", lw=1.2, label="estimated")
        ax.set_ylabel(name)
    axes[0, 1].legend(loc="best", fontsize=8)
    axes[2, 1].set_xlabel("time (s)")
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_run(run: SyntheticRun, path: Path, title: str = "") -> Path:
    """A closed-form run (``rtp simulate``) as Figs. 5-5 to 5-8 show a run."""
    return _thesis_figure(run.t, run.u, run.t, run.error, run.r_true, run.r_hat, run.settle_s, title, path)


def plot_recording(analysis: RunAnalysis, path: Path) -> Path:
    """A recorded run as Figs. 5-5 to 5-8 show one: the velocities as received, the estimates the workstation
    published (frames without a valid estimate left out)."""
    a = analysis
    valid = a.valid[:, None]
    return _thesis_figure(a.velocity_t_s, a.velocity_received, a.t_s, np.where(valid, a.error, np.nan), a.truth,
                          np.where(valid, a.estimate, np.nan), a.settle_s, f"{a.experiment} ({a.mode}, seed {a.seed})",
                          path)


def plot_estimators(name: str, curves: dict[str, tuple[np.ndarray, np.ndarray]], path: Path, seed: int) -> Path:
    """|estimate - truth| of each estimator on one set (curves: estimator -> (t, |e|)), log scale."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for est, (t, e) in curves.items():
        ax.semilogy(t, e, label=est, lw=1.2)
    for level in (0.05, 0.02):
        ax.axhline(level, color="grey", lw=0.6, ls="--")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|estimate - truth| (m)")
    ax.set_title(f"{name}: estimation error, seed {seed}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
