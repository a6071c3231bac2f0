"""Observer gains from an experiment config: the set's printed K and Y, or the LMI of Eq. 3-23 (Section 3.6)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from rt_pipeline.core.design.lmi import (
    DesignOptions,
    GainDesign,
    StateBounds,
    derived_beta,
    design_gains,
    max_feasible_beta,
)
from rt_pipeline.core.design.uio_matrices import (
    C_IMAGE,
    ObserverMatrices,
    check_rank_conditions,
    nominal_A,
    observer_matrices,
)
from rt_pipeline.errors import DesignError
from rt_pipeline.experiment.config import ExperimentConfig

#: where gains come from: the LMI design, or the set's printed K and Y
SOURCES = ("design", "thesis")


@dataclass(frozen=True)
class Gains:
    """Observer gains and where they came from."""

    source: str  # "design" or "thesis"
    a_matrix: str  # "nominal" or "thesis"
    beta: float
    beta_derived: tuple[float, float, float]  # (beta, gamma1, gamma2) from the bounds
    matrices: ObserverMatrices
    design: GainDesign | None


def state_bounds(cfg: ExperimentConfig) -> StateBounds:
    b = cfg.bounds
    return StateBounds(b.x1, b.x2, b.x3, b.camera_linear_max_mps, b.camera_angular_max_radps)


def choose_A(cfg: ExperimentConfig, which: str | None = None) -> np.ndarray:
    """The design matrix A: ``nominal`` (Chapter 6, from the set's nominal velocities) or ``thesis``."""
    which = which or cfg.observer.a_matrix
    if which == "thesis":
        if cfg.thesis is None:
            raise DesignError("config", f"{cfg.source}: A = 'thesis' needs a [thesis] section")
        return np.array(cfg.thesis.A, dtype=float)
    if which == "nominal":
        return nominal_A(cfg.camera_motion.linear_mps, cfg.camera_motion.angular_radps)
    raise ValueError(f"A must be 'thesis' or 'nominal', got {which!r}")


def make_gains(cfg: ExperimentConfig, source: str = "design", a_matrix: str | None = None,
               beta: float | None = None, uub: bool | None = None, find_max_beta: bool = True) -> Gains:
    """Gains from ``source``: the set's printed K and Y ("thesis"), or the LMI of Eq. 3-23 ("design") with the
    config's A, beta and UUB choice unless given here. ``find_max_beta``: on an infeasible LMI, search the
    largest feasible beta for the error message (a few more solves)."""
    if source not in SOURCES:
        raise ValueError(f"gains source must be one of {SOURCES}, got {source!r}")
    D = np.array(cfg.observer.D, dtype=float)
    if source == "thesis":
        if cfg.thesis is None:
            raise DesignError("config", f"{cfg.source}: gains = 'thesis' needs a [thesis] section")
        A = choose_A(cfg, "thesis")
        m = observer_matrices(A, C_IMAGE, D, cfg.thesis.K, cfg.thesis.Y)
        derived = derived_beta(state_bounds(cfg), A)
        return Gains("thesis", "thesis", float("nan"), derived, m, None)
    which = a_matrix or cfg.observer.a_matrix
    A = choose_A(cfg, which)
    rank = check_rank_conditions(A, C_IMAGE, D)
    if not rank.ok:
        raise DesignError(rank.condition, f"rank condition {rank.condition} fails: {rank.detail}")
    derived = derived_beta(state_bounds(cfg), A)
    if beta is None:
        beta = derived[0] if cfg.observer.beta == "derived" else float(cfg.observer.beta)
    options = DesignOptions(
        beta=float(beta),
        uub=cfg.observer.uub if uub is None else uub,
        decay_rate=cfg.observer.decay_rate_per_s,
        margin=cfg.observer.lmi_margin,
        p_min=cfg.observer.lmi_margin,
    )
    design = design_gains(A, D, options, check_rank=False)
    if not design.feasible:
        best = max_feasible_beta(A, D, replace(options, beta=max(options.beta, 1e-3))) if find_max_beta else None
        hint = f"; largest feasible beta = {best:.4g}" if best is not None else ""
        raise DesignError("LMI Eq. 3-23", f"LMI Eq. 3-23 infeasible at beta = {options.beta:.4g}{hint}", best)
    assert design.matrices is not None
    return Gains("design", which, options.beta, derived, design.matrices, design)
