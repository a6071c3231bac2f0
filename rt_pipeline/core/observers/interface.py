"""The one interface every estimator implements, and what the UIO's gain policies implement.

An ``Estimator`` is a real-time step object: built once, ``reset(t, y, x3_hat)`` at the first tracked frame
(and after a gap), then ``update(t, y, velocity) -> ObserverStatus`` per frame, with y the normalised image
coordinates (Eq. 2-13) and ``velocity`` the camera twist u = [v_c, omega] (camera frame, camera relative to the
world, Eq. 2-3) as a constant or as a function of time. It reads back ``x_hat`` = [X/Z, Y/Z, 1/Z] and
``position`` = [X, Y, Z] (Eq. 2-8), and times itself (``last_update_ns``, ``max_update_ns``).

A ``GainPolicy`` says where the UIO's N, L and A come from (Eq. 3-6, with E and M constant): fixed
(``uio.ConstantGains``), scheduled on the twist at every RK4 stage (``scheduled.ScheduledGains``) or advanced
frame by frame by a Riccati equation (``riccati.RiccatiGains``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from enum import IntEnum
from typing import Protocol, runtime_checkable

from rt_pipeline.core.design.uio_matrices import ObserverMatrices

VelocityInput = Sequence[float] | Callable[[float], Sequence[float]]
#: a matrix as row tuples of plain floats (the hot path's format)
Rows = tuple[tuple[float, ...], ...]


class ObserverStatus(IntEnum):
    """Result of one ``update``; values >= 0 mean an estimate was produced."""

    OK = 0
    DEPTH_CLAMPED = 1
    NOT_INITIALISED = -1
    TIME_NOT_INCREASING = -2
    NON_FINITE = -3
    DEPTH_NOT_POSITIVE = -4


@runtime_checkable
class Estimator(Protocol):
    """What the workstation runs on each tracked frame (module docstring)."""

    x_hat: tuple[float, float, float]
    last_update_ns: int
    max_update_ns: int

    def reset(self, t: float, y: Sequence[float], x3_hat: float) -> None: ...

    def update(self, t: float, y: Sequence[float], velocity: VelocityInput) -> ObserverStatus: ...

    @property
    def position(self) -> tuple[float, float, float]: ...


class GainPolicy(Protocol):
    """The UIO's N, L and A over time; ``matrices`` holds the constant E and M (and the starting N, L, A)."""

    matrices: ObserverMatrices

    def restart(self) -> None:
        """The observer (re)starts from a measurement."""

    def at(self, u: Sequence[float]) -> tuple[Rows, Rows, Rows]:
        """(N, L, A) as row tuples at twist u (asked at every RK4 stage)."""

    def advance(self, dt: float, x_hat: Sequence[float], u: Sequence[float]) -> None:
        """An update over dt was accepted; x_hat and u are the estimate and the twist at the interval's start."""


def refuse_update(initialised: bool, t_prev: float, t: float, y: Sequence[float]) -> ObserverStatus | None:
    """Why an estimator must not take measurement y at time t (None: it may): not started, time not
    increasing, or a non-finite y."""
    if not initialised:
        return ObserverStatus.NOT_INITIALISED
    if not t - t_prev > 0.0:
        return ObserverStatus.TIME_NOT_INCREASING
    if not (math.isfinite(float(y[0])) and math.isfinite(float(y[1]))):
        return ObserverStatus.NON_FINITE
    return None


def position_of(x: Sequence[float]) -> tuple[float, float, float]:
    """Camera-frame position [X, Y, Z] = [x1/x3, x2/x3, 1/x3] of a state estimate (Eq. 2-8), plain floats; NaN
    when x3 <= 0 (the per-frame form of ``perspective.position_from_state``)."""
    x1, x2, x3 = x[0], x[1], x[2]
    if not x3 > 0.0:
        return (math.nan, math.nan, math.nan)
    return (x1 / x3, x2 / x3, 1.0 / x3)


def velocity_function(velocity: VelocityInput) -> Callable[[float], Sequence[float]]:
    """The camera twist as a function of time: ``velocity`` itself, or a constant one."""
    return velocity if callable(velocity) else (lambda _t, _u=velocity: _u)
