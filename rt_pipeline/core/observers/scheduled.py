"""The UIO of Eq. 3-5 with its gains scheduled on the measured camera velocity over a polytopic design
(``rt_pipeline.core.design.polytopic``): K(u), N(u), L(u), A(u) interpolated with the multilinear weights of the
velocity box's vertices, evaluated at every RK4 stage's twist (``UnknownInputObserver(ScheduledGains(design))``).
M and E are constant (one Y), so x_hat = z - E y stays continuous. Pure; no I/O.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from enum import IntEnum

import numpy as np

from rt_pipeline.core.design.polytopic import PolytopicDesign, a_matrix
from rt_pipeline.core.design.uio_matrices import observer_matrices
from rt_pipeline.core.observers.interface import Rows


class GainStatus(IntEnum):
    """Result of ``ScheduledGains.update``: IN_BOX (the guarantee holds) or OUTSIDE_BOX (clamped, no guarantee)."""

    IN_BOX = 0
    OUTSIDE_BOX = 1


class ScheduledGains:
    """Gains K(u), N(u), L(u), A(u) for the current twist, interpolated over a ``PolytopicDesign``.

    Built once; ``update(v, w)`` writes into the preallocated arrays ``K``, ``N``, ``L``, ``A`` (and ``weights``)
    and returns a ``GainStatus``. ``M``, ``E``, ``P`` are constant. ``guarantee`` states what holds.

    It is the UIO's gain policy (``interface.GainPolicy``): ``UnknownInputObserver(ScheduledGains(design))``
    evaluates (N, L, A) at every RK4 stage's twist (``at``); ``matrices`` are those at the box's centre.
    """

    def __init__(self, design: PolytopicDesign) -> None:
        self.design = design
        self.guarantee = design.guarantee
        self.M = design.M.copy()
        self.E = design.E.copy()
        self.P = design.P.copy()
        self.box = design.box
        self._sched = [(i, design.box.lo[i], design.box.hi[i] - design.box.lo[i]) for i in design.scheduled]
        nv = design.n_vertices
        self._bits = list(itertools.product((0, 1), repeat=len(self._sched)))
        assert len(self._bits) == nv
        self._stack = np.ascontiguousarray(np.hstack([
            design.K_vertices.reshape(nv, 6), design.N_vertices.reshape(nv, 9), design.L_vertices.reshape(nv, 6),
            design.A_vertices.reshape(nv, 9)]))
        self._out = np.zeros(30)
        self.K = self._out[0:6].reshape(3, 2)
        self.N = self._out[6:15].reshape(3, 3)
        self.L = self._out[15:21].reshape(3, 2)
        self.A = self._out[21:30].reshape(3, 3)
        self.weights = np.zeros(nv)
        self._rows = [tuple(float(v) for v in row) for row in self._stack]
        self._lo = design.box.lo
        self._hi = design.box.hi
        self._last_u: tuple[float, ...] | None = None
        self._last_tuples: tuple | None = None
        self.updates = 0
        self.outside = 0
        self.update(design.box.centre[:3], design.box.centre[3:])
        self.updates = 0
        self.matrices = observer_matrices(a_matrix(design.box.centre, design.options.a_model,
                                                   design.options.x_nominal), design.C, design.D, self.K.copy(),
                                          design.Y)

    def restart(self) -> None:
        pass

    def advance(self, dt: float, x_hat: Sequence[float], u: Sequence[float]) -> None:
        pass

    def at(self, u: Sequence[float]) -> tuple[Rows, Rows, Rows]:
        """(N, L, A) at the twist u (``tuples_at``)."""
        return self.tuples_at(u)

    def _weights(self, u: Sequence[float]) -> tuple[list[float], bool]:
        inside = True
        for v, a, b in zip(u, self._lo, self._hi, strict=True):
            if v < a - 1e-12 or v > b + 1e-12:
                inside = False
        frac = []
        for i, lo, span in self._sched:
            s = (u[i] - lo) / span
            frac.append(0.0 if s < 0.0 else 1.0 if s > 1.0 else s)
        weights = []
        for bits in self._bits:
            w = 1.0
            for s, b in zip(frac, bits, strict=True):
                w *= s if b else 1.0 - s
            weights.append(w)
        return weights, inside

    def update(self, v: Sequence[float], w: Sequence[float]) -> GainStatus:
        """Gains at the twist (v_c, omega) (camera frame); clamped onto the box outside it."""
        u = (float(v[0]), float(v[1]), float(v[2]), float(w[0]), float(w[1]), float(w[2]))
        weights, inside = self._weights(u)
        self.weights[:] = weights
        np.dot(self.weights, self._stack, out=self._out)
        self.updates += 1
        if not inside:
            self.outside += 1
            return GainStatus.OUTSIDE_BOX
        return GainStatus.IN_BOX

    def tuples_at(self, u: Sequence[float]) -> tuple[tuple, tuple, tuple]:
        """(N, L, A) at the twist u as nested float tuples (the UIO's hot-path format); cached for a repeated u."""
        key = tuple(u)
        if key == self._last_u and self._last_tuples is not None:
            return self._last_tuples
        weights, _ = self._weights(key)
        acc = [0.0] * 24
        for wv, row in zip(weights, self._rows, strict=True):
            if wv == 0.0:
                continue
            for k in range(24):
                acc[k] += wv * row[6 + k]
        N = (tuple(acc[0:3]), tuple(acc[3:6]), tuple(acc[6:9]))
        L = (tuple(acc[9:11]), tuple(acc[11:13]), tuple(acc[13:15]))
        A = (tuple(acc[15:18]), tuple(acc[18:21]), tuple(acc[21:24]))
        self._last_u = key
        self._last_tuples = (N, L, A)
        return self._last_tuples
