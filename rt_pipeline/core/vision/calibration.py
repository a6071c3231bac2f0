"""Camera-matrix optimisation by linear least squares (Jang 2012, Section 2.3, Eqs. 2-13 to 2-15).

From n correspondences of normalised coordinates (m1, m2) = (X/Z, Y/Z) and pixels (u, v), with the model
u = f m1 + cx, v = alpha f m2 + cy (Eq. 2-13, zero skew), stack

    S theta = beta,   S = [[m1_i, 0, 1, 0], [0, m2_i, 0, 1]] (2n x 4),  theta = [f, alpha f, cx, cy],
    beta = [u_1, v_1, ..., u_n, v_n],

and theta_hat = argmin ||S theta - beta||^2 = S^+ beta (Eq. 2-15). Pure numpy; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class CalibrationResult:
    """theta = [f, alpha f, cx, cy] (px), its Kc, the residual RMS (px, per point) and 1-sigma errors."""

    theta: Array
    K_c: Array
    residual_rms_px: float
    theta_std: Array
    n: int


def regression_matrix(m: ArrayLike) -> Array:
    """S of Eq. 2-14 from an (n, 2) array of normalised coordinates."""
    m = np.asarray(m, dtype=float)
    n = m.shape[0]
    S = np.zeros((2 * n, 4))
    S[0::2, 0] = m[:, 0]
    S[0::2, 2] = 1.0
    S[1::2, 1] = m[:, 1]
    S[1::2, 3] = 1.0
    return S


def calibrate(m: ArrayLike, pixels: ArrayLike) -> CalibrationResult:
    """Least-squares Kc from normalised coordinates m (n, 2) and pixels (n, 2), Eq. 2-15."""
    m = np.asarray(m, dtype=float)
    pixels = np.asarray(pixels, dtype=float)
    if m.ndim != 2 or m.shape[1] != 2 or pixels.shape != m.shape:
        raise ValueError(f"need matching (n, 2) arrays, got m {m.shape} and pixels {pixels.shape}")
    if not (np.all(np.isfinite(m)) and np.all(np.isfinite(pixels))):
        raise ValueError("correspondences contain a non-finite value")
    S = regression_matrix(m)
    if np.linalg.matrix_rank(S) < 4:
        raise ValueError("correspondences do not determine Kc: need at least two distinct m1 and two distinct m2")
    beta = pixels.reshape(-1)
    theta, *_ = np.linalg.lstsq(S, beta, rcond=None)
    residual = S @ theta - beta
    dof = max(1, beta.size - 4)
    sigma2 = float(residual @ residual) / dof
    cov = sigma2 * np.linalg.inv(S.T @ S)
    f, af, cx, cy = theta
    K_c = np.array([[f, 0.0, cx], [0.0, af, cy], [0.0, 0.0, 1.0]])
    rms = float(np.sqrt(np.mean(np.sum(residual.reshape(-1, 2) ** 2, axis=1))))  # per point, Euclidean
    return CalibrationResult(theta, K_c, rms, np.sqrt(np.diag(cov)), m.shape[0])
