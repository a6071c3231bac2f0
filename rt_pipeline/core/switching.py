"""A UIO whose gain falls as its error falls: a ladder of noise-aware designs, switched on a schedule, with a
dwell-time certificate at every switch (the thesis's Chapter 6: re-design with a certificate each time).

Why. A constant-gain observer trades speed against noise once for the whole run: its decay rate alpha sets
both how fast the initial error dies and how much pixel noise gets through (the noise RMS grows about linearly
in alpha along the Pareto front, ``rt_pipeline.core.noise_aware``). A Kalman filter's gain falls as its
covariance shrinks; this does the same with the thesis's observer structure.

The schedule (``rung_schedule``), on the model only. With design i the error energy relaxes towards the design's
noise floor f_i (its Lyapunov RMS from the pixel noise) at its depth rate r_i,

    d(e^2)/dt = -2 r_i (e^2 - f_i^2)                                                                 (S1)

and the next rung is taken as soon as e^2 falls faster there: e^2 < (r_i f_i^2 - r_(i+1) f_(i+1)^2) / (r_i -
r_(i+1)). Both r and f grow about linearly in the design's rate alpha (f = n alpha, r = d alpha), so in the limit
of a fine ladder the rule picks alpha* = e / (sqrt(3) n): the gain shrinks with the error, e ~ 1/sqrt(t), the
averaging a Kalman filter does. The ladder is geometric (``rt_pipeline.estimators``).

The certificate (``dwell_time_s``). Design i certifies V_i = e' P_i e with V_i' <= -2 a_i V_i (a_i: its certified
error rate). At a switch V_(i+1) <= mu_i V_i with mu_i = lambda_max(P_i^-1 P_(i+1)). If rung i is kept at least
tau_i = ln(mu_i) / (2 a_i), the composite V decreases across the switch: V_(i+1)(t_(i+1)) <= mu_i exp(-2 a_i tau_i)
V_i(t_i) <= V_i(t_i). The schedule delays a switch until its dwell has passed, so V never increases at a switch,
and after the last switch the last design's exponential bound holds. As for every design here, the rates are
certified at the set's nominal velocities (DESIGN.md section 5): they are the model's guarantee, not the plant's.

Pure: numpy only, no I/O.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rt_pipeline.core.uio import ObserverStatus, UnknownInputObserver
from rt_pipeline.core.uio_matrices import ObserverMatrices


def dwell_time_s(P_from: np.ndarray, P_to: np.ndarray, rate_from: float) -> tuple[float, float]:
    """(mu, tau): the jump bound V_to <= mu V_from at a switch, and the dwell tau = ln(mu) / (2 rate_from) in the
    mode left that makes the composite Lyapunov function non-increasing across the switch (0 when mu <= 1)."""
    if not rate_from > 0.0:
        raise ValueError(f"the certified rate must be > 0, got {rate_from}")
    mu = float(np.max(np.linalg.eigvals(np.linalg.solve(P_from, P_to)).real))
    return mu, max(0.0, math.log(mu)) / (2.0 * rate_from)


def rung_schedule(depth_rates: Sequence[float], noise_floors_m: Sequence[float], initial_error_m: float,
                  duration_s: float, dt_s: float = 0.01) -> tuple[float, ...]:
    """Switch times (s) down a ladder of designs, each with its own depth rate r_i (1/s) and noise floor f_i (m,
    the RMS the design settles to): (S1) per rung, d(e^2)/dt = -2 r_i (e^2 - f_i^2), and the switch from i to
    i+1 once e^2 falls faster on rung i+1, e^2 < (r_i f_i^2 - r_(i+1) f_(i+1)^2) / (r_i - r_(i+1))."""
    r, f = list(map(float, depth_rates)), list(map(float, noise_floors_m))
    if len(r) != len(f) or not r:
        raise ValueError("one depth rate and one noise floor per rung")
    if any(b >= a for a, b in itertools.pairwise(r)) or any(b >= a for a, b in itertools.pairwise(f)):
        raise ValueError(f"depth rates and noise floors must fall down the ladder, got {r}, {f}")
    e2, i, t = initial_error_m ** 2, 0, 0.0
    switches: list[float] = []
    while t < duration_s and i < len(r) - 1:
        e2 = f[i] ** 2 + (e2 - f[i] ** 2) * math.exp(-2.0 * r[i] * dt_s)
        t += dt_s
        if e2 < (r[i] * f[i] ** 2 - r[i + 1] * f[i + 1] ** 2) / (r[i] - r[i + 1]):
            switches.append(t)
            i += 1
    return tuple(switches)


@dataclass(frozen=True)
class SwitchedGains:
    """The ladder as designed: per rung its matrices, P and certified error rate; the switch times (s from the
    observer's first measurement) after the dwell times; per switch mu and the dwell it needed."""

    matrices: tuple[ObserverMatrices, ...]
    P: tuple[np.ndarray, ...]
    rates: tuple[float, ...]
    certified_rates: tuple[float, ...]
    switch_times_s: tuple[float, ...]
    mu: tuple[float, ...]
    dwell_s: tuple[float, ...]

    def __post_init__(self) -> None:
        n = len(self.matrices)
        if not (n >= 1 and len(self.P) == len(self.rates) == len(self.certified_rates) == n
                and len(self.switch_times_s) == len(self.mu) == len(self.dwell_s) == n - 1):
            raise ValueError("a ladder of n rungs needs n matrices, P, rates and n - 1 switches")

    @classmethod
    def certify(cls, matrices: Sequence[ObserverMatrices], P: Sequence[np.ndarray], rates: Sequence[float],
                certified_rates: Sequence[float], planned_switch_s: Sequence[float]) -> SwitchedGains:
        """The planned switches, each delayed until the rung it leaves has dwelt ``dwell_time_s``."""
        times, mus, dwells = [], [], []
        entered = 0.0
        for i, planned in enumerate(planned_switch_s):
            mu, tau = dwell_time_s(P[i], P[i + 1], certified_rates[i])
            at = max(planned, entered + tau)
            times.append(at)
            mus.append(mu)
            dwells.append(tau)
            entered = at
        n = len(planned_switch_s) + 1
        return cls(tuple(matrices[:n]), tuple(np.asarray(p, float) for p in P[:n]), tuple(map(float, rates[:n])),
                   tuple(map(float, certified_rates[:n])), tuple(times), tuple(mus), tuple(dwells))

    def certificate(self) -> str:
        """The guarantee in one line, for the reports."""
        if len(self.rates) == 1:
            return f"one design: V' <= -2 ({self.certified_rates[0]:.3g}) V"
        bound = 1.0
        entered = 0.0
        for i, at in enumerate(self.switch_times_s):
            bound *= self.mu[i] * math.exp(-2.0 * self.certified_rates[i] * (at - entered))
            entered = at
        return (f"{len(self.switch_times_s)} switches, each after its dwell time (max "
                f"{max(self.dwell_s):.2f} s): V non-increasing at every switch; V(last switch) <= {bound:.3g} V(0), "
                f"then V' <= -2 ({self.certified_rates[-1]:.3g}) V")


class SwitchedObserver(UnknownInputObserver):
    """The UIO of Eq. 3-5 stepping through ``SwitchedGains``: at the first measurement at or after a switch time
    it takes the next rung's matrices, keeping x_hat (z = x_hat + E y), then integrates as the UIO does. The
    schedule's clock is the time since the first ``reset``; a later reset (a restart after a gap) keeps the
    rung reached. Same interface as ``UnknownInputObserver``."""

    def __init__(self, gains: SwitchedGains, substep_s: float = 1.0 / 300.0, hold: str = "linear",
                 x3_limits: tuple[float, float] | None = None) -> None:
        super().__init__(gains.matrices[0], substep_s=substep_s, hold=hold, x3_limits=x3_limits)
        self.gains = gains
        self.rung = 0
        self._t0: float | None = None

    def reset(self, t: float, y: Sequence[float], x3_hat: float) -> None:
        if self._t0 is None:
            self._t0 = float(t)
        super().reset(t, y, x3_hat)

    def _take_rung(self, k: int) -> None:
        self._load(self.gains.matrices[k])
        x1, x2, x3 = self.x_hat
        y1, y2 = self.y
        E = self._E
        self.z = (x1 + E[0][0] * y1 + E[0][1] * y2, x2 + E[1][0] * y1 + E[1][1] * y2,
                  x3 + E[2][0] * y1 + E[2][1] * y2)
        self.rung = k

    def update(self, t: float, y: Sequence[float], velocity) -> ObserverStatus:
        times = self.gains.switch_times_s
        if self._t0 is not None and self._initialised:
            while self.rung < len(times) and t - self._t0 >= times[self.rung]:
                self._take_rung(self.rung + 1)
        return super().update(t, y, velocity)


__all__ = ["SwitchedGains", "SwitchedObserver", "dwell_time_s", "rung_schedule"]
