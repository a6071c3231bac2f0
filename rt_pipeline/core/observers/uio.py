"""The unknown input observer of Eq. 3-5 as a real-time step object (Jang 2012, Section 3.2).

    z'    = N z + L y + M f_bar(x_hat, u) + M g(y, u),   f_bar(x, u) = f(x, u) - A x
    x_hat = z - E y

Built once from ``ObserverMatrices`` (Eq. 3-6, constant gains) or from a ``GainPolicy`` (``interface``) whose
N, L and A may change with the twist or over time while E and M stay constant, so that z = x_hat + E y is
continuous when they change. ``update(t, y, velocity)`` integrates z from the previous measurement time to ``t``
with RK4 substeps no longer than ``substep_s``; between the two measurements y is interpolated linearly (or held,
``hold="zoh"``), and the camera velocity u = [v_c, omega] (camera frame, camera relative to the world, Eq. 2-3)
is asked for at every RK4 stage time. The hot path is plain float arithmetic on row tuples: numpy calls on
3-vectors cost more than the arithmetic they do.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

from rt_pipeline.core.design.uio_matrices import ObserverMatrices, observer_matrices
from rt_pipeline.core.observers.interface import (
    GainPolicy,
    ObserverStatus,
    Rows,
    VelocityInput,
    position_of,
    refuse_update,
    velocity_function,
)


def as_rows(m, shape: tuple[int, int]) -> Rows:
    """A matrix as row tuples of floats, its shape checked."""
    if m.shape != shape:
        raise ValueError(f"expected shape {shape}, got {m.shape}")
    return tuple(tuple(float(v) for v in row) for row in m)


class ConstantGains:
    """The gain policy of a UIO designed once: N, L and A fixed (Eq. 3-6)."""

    def __init__(self, matrices: ObserverMatrices) -> None:
        self.matrices = matrices
        self._rows = (as_rows(matrices.N, (3, 3)), as_rows(matrices.L, (3, 2)), as_rows(matrices.A, (3, 3)))

    def restart(self) -> None:
        pass

    def at(self, u: Sequence[float]) -> tuple[Rows, Rows, Rows]:
        return self._rows

    def advance(self, dt: float, x_hat: Sequence[float], u: Sequence[float]) -> None:
        pass


class UnknownInputObserver:
    """UIO step object: ``reset`` once, then ``update`` per measurement; read ``x_hat`` and ``position``.

    ``gains``: the matrices of Eq. 3-6 (constant gains) or a ``GainPolicy``; its E and M must not change."""

    def __init__(
        self,
        gains: ObserverMatrices | GainPolicy,
        substep_s: float = 1.0 / 300.0,
        hold: str = "linear",
        x3_limits: tuple[float, float] | None = None,
    ) -> None:
        if not (substep_s > 0.0 and math.isfinite(substep_s)):
            raise ValueError(f"substep_s must be positive, got {substep_s}")
        if hold not in ("linear", "zoh"):
            raise ValueError(f"hold must be 'linear' or 'zoh', got {hold!r}")
        if x3_limits is not None and not 0.0 < x3_limits[0] < x3_limits[1]:
            raise ValueError(f"x3_limits must satisfy 0 < lo < hi, got {x3_limits}")
        self.substep_s = float(substep_s)
        self.hold = hold
        self.x3_limits = x3_limits
        self.gains: GainPolicy = ConstantGains(gains) if isinstance(gains, ObserverMatrices) else gains
        self.matrices = self.gains.matrices
        self._M = as_rows(self.matrices.M, (3, 3))
        self._E = as_rows(self.matrices.E, (3, 2))
        self._gains_at = self.gains.at
        self._initialised = False
        self.t = 0.0
        self.z = (0.0, 0.0, 0.0)
        self.x_hat = (math.nan, math.nan, math.nan)
        self.y = (0.0, 0.0)
        self.steps = 0
        self.updates = 0
        self.last_update_ns = 0
        self.max_update_ns = 0

    @classmethod
    def from_gains(cls, A, C, D, K, Y, **options) -> UnknownInputObserver:
        """Build from the design matrices and gains: E, M, N, L are computed once here (Eq. 3-6)."""
        return cls(observer_matrices(A, C, D, K, Y), **options)

    def reset(self, t: float, y: Sequence[float], x3_hat: float) -> None:
        """Start at time t from the measurement y and a depth guess x3_hat = 1/Z_hat (x_hat = [y1, y2, x3_hat])."""
        if not x3_hat > 0.0:
            raise ValueError(f"initial x3_hat = 1/Z must be positive, got {x3_hat}")
        y1, y2 = float(y[0]), float(y[1])
        self.gains.restart()
        E = self._E
        self.z = (
            y1 + E[0][0] * y1 + E[0][1] * y2,
            y2 + E[1][0] * y1 + E[1][1] * y2,
            x3_hat + E[2][0] * y1 + E[2][1] * y2,
        )
        self.t = float(t)
        self.y = (y1, y2)
        self.x_hat = (y1, y2, float(x3_hat))
        self._initialised = True

    # -- the model ------------------------------------------------------------------------------------
    def _z_dot(self, z0: float, z1: float, z2: float, y1: float, y2: float, u: Sequence[float]):
        E, M = self._E, self._M
        N, L, A = self._gains_at(u)
        vx, vy, vz, wx, wy, wz = u[0], u[1], u[2], u[3], u[4], u[5]
        h1 = z0 - E[0][0] * y1 - E[0][1] * y2
        h2 = z1 - E[1][0] * y1 - E[1][1] * y2
        h3 = z2 - E[2][0] * y1 - E[2][1] * y2
        # f_bar(x_hat) + g(y): Eq. 2-12 with the measured y in g and x_hat in f
        q1 = (h1 * vz - vx) * h3 - (A[0][0] * h1 + A[0][1] * h2 + A[0][2] * h3) \
            + y1 * y2 * wx - wy - y1 * y1 * wy + y2 * wz
        q2 = (h2 * vz - vy) * h3 - (A[1][0] * h1 + A[1][1] * h2 + A[1][2] * h3) \
            + wx + y2 * y2 * wx - y1 * y2 * wy - y1 * wz
        q3 = vz * h3 * h3 + (h2 * wx - h1 * wy) * h3 - (A[2][0] * h1 + A[2][1] * h2 + A[2][2] * h3)
        return (
            N[0][0] * z0 + N[0][1] * z1 + N[0][2] * z2 + L[0][0] * y1 + L[0][1] * y2
            + M[0][0] * q1 + M[0][1] * q2 + M[0][2] * q3,
            N[1][0] * z0 + N[1][1] * z1 + N[1][2] * z2 + L[1][0] * y1 + L[1][1] * y2
            + M[1][0] * q1 + M[1][1] * q2 + M[1][2] * q3,
            N[2][0] * z0 + N[2][1] * z1 + N[2][2] * z2 + L[2][0] * y1 + L[2][1] * y2
            + M[2][0] * q1 + M[2][1] * q2 + M[2][2] * q3,
        )

    def rk4_step(self, h: float, ya: Sequence[float], ym: Sequence[float], yb: Sequence[float],
                 ua: Sequence[float], um: Sequence[float], ub: Sequence[float]) -> None:
        """One RK4 step of length h on z: y and u at the start (a), middle (m) and end (b) of the step."""
        z0, z1, z2 = self.z
        f = self._z_dot
        k1 = f(z0, z1, z2, ya[0], ya[1], ua)
        hh = 0.5 * h
        k2 = f(z0 + hh * k1[0], z1 + hh * k1[1], z2 + hh * k1[2], ym[0], ym[1], um)
        k3 = f(z0 + hh * k2[0], z1 + hh * k2[1], z2 + hh * k2[2], ym[0], ym[1], um)
        k4 = f(z0 + h * k3[0], z1 + h * k3[1], z2 + h * k3[2], yb[0], yb[1], ub)
        s = h / 6.0
        self.z = (
            z0 + s * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            z1 + s * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            z2 + s * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
        )
        self.steps += 1

    # -- per measurement ------------------------------------------------------------------------------
    def update(self, t: float, y: Sequence[float], velocity: VelocityInput) -> ObserverStatus:
        """Integrate from the previous measurement time to t, then take x_hat = z - E y at the new y."""
        start = time.perf_counter_ns()
        refused = refuse_update(self._initialised, self.t, t, y)
        if refused is not None:
            return refused
        t0 = self.t
        dt = t - t0
        y1b, y2b = float(y[0]), float(y[1])
        y1a, y2a = self.y
        velocity_at = velocity_function(velocity)
        n = max(1, math.ceil(dt / self.substep_s - 1e-9))
        h = dt / n
        saved_z, x_start = self.z, self.x_hat
        linear = self.hold == "linear"
        ua = u_start = velocity_at(t0)
        for i in range(n):
            ta = t0 + i * h
            if linear:
                fa, fm, fb = i / n, (i + 0.5) / n, (i + 1.0) / n
                ya = (y1a + fa * (y1b - y1a), y2a + fa * (y2b - y2a))
                ym = (y1a + fm * (y1b - y1a), y2a + fm * (y2b - y2a))
                yb = (y1a + fb * (y1b - y1a), y2a + fb * (y2b - y2a))
            else:
                ya = ym = yb = (y1a, y2a)
            um = velocity_at(ta + 0.5 * h)
            ub = velocity_at(ta + h)
            self.rk4_step(h, ya, ym, yb, ua, um, ub)
            ua = ub
        z0, z1, z2 = self.z
        if not (math.isfinite(z0) and math.isfinite(z1) and math.isfinite(z2)):
            self.z = saved_z
            return ObserverStatus.NON_FINITE
        E = self._E
        x3 = z2 - E[2][0] * y1b - E[2][1] * y2b
        status = ObserverStatus.OK
        if self.x3_limits is not None and not self.x3_limits[0] <= x3 <= self.x3_limits[1]:
            x3 = min(max(x3, self.x3_limits[0]), self.x3_limits[1])
            self.z = (z0, z1, x3 + E[2][0] * y1b + E[2][1] * y2b)
            status = ObserverStatus.DEPTH_CLAMPED
        self.x_hat = (z0 - E[0][0] * y1b - E[0][1] * y2b, z1 - E[1][0] * y1b - E[1][1] * y2b, x3)
        self.t = float(t)
        self.y = (y1b, y2b)
        self.updates += 1
        if not x3 > 0.0:
            status = ObserverStatus.DEPTH_NOT_POSITIVE
        else:
            self.gains.advance(dt, x_start, u_start)
        elapsed = time.perf_counter_ns() - start
        self.last_update_ns = elapsed
        self.max_update_ns = max(self.max_update_ns, elapsed)
        return status

    @property
    def position(self) -> tuple[float, float, float]:
        """Estimated camera-frame position (``position_of``)."""
        return position_of(self.x_hat)
