"""Correspondences for the camera-matrix optimisation from a static-point run (Jang 2012, Sections 2.3, 5.1).

The thesis optimises Kc from "corresponding sets of (m1_i(t), m2_i(t)) and (u_i(t), v_i(t)) obtained from a
static point" (Set 1 of Experiment I): the normalised coordinates m = [X/Z, Y/Z] come from the robots' ground
truth (forward kinematics, r_obj/cam = R^T (r_obj - r_cam)), the pixels from the tracker. This module pairs them
frame by frame, keeping only frames the tracker reports as TRACKED (an ACQUIRED frame is a fresh detection, LOST
and the other flags have no pixel), and dropping any non-finite pair. `rt_pipeline.core.vision.calibration.calibrate`
turns the result into Kc (Eq. 2-15); `rt_pipeline.io.correspondences` writes it as the CSV `rtp calibrate` reads.
Pure numpy; no I/O.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rt_pipeline.core.vision.calibration import CalibrationResult, calibrate
from rt_pipeline.core.vision.tracker import TrackQuality

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Correspondences:
    """Matched normalised coordinates m (n, 2) and pixels (n, 2), the frame index of each, and what was dropped."""

    m: Array
    pixels: Array
    frame_index: NDArray[np.int64]
    dropped_quality: int
    dropped_non_finite: int

    @property
    def n(self) -> int:
        return int(self.m.shape[0])


def normalised_from_camera_points(r: ArrayLike) -> Array:
    """m = [X/Z, Y/Z] (Eq. 2-8) of camera-frame points r (n, 3); Z must be positive."""
    r = np.atleast_2d(np.asarray(r, dtype=float))
    if r.shape[1] != 3:
        raise ValueError(f"r must be an (n, 3) array of camera-frame points, got shape {r.shape}")
    if np.any(~(r[:, 2] > 0.0)):
        raise ValueError("depth Z must be positive (point in front of the camera)")
    return r[:, :2] / r[:, 2:3]


def build_correspondences(m_true: ArrayLike, pixels: ArrayLike, quality: ArrayLike,
                          keep: Iterable[int] = (TrackQuality.TRACKED,)) -> Correspondences:
    """Pair the ground-truth normalised coordinates with the tracked pixels of the frames whose quality is in
    ``keep`` (default: TRACKED only). Shapes: m_true (n, 2), pixels (n, 2), quality (n,)."""
    m = np.asarray(m_true, dtype=float)
    px = np.asarray(pixels, dtype=float)
    q = np.asarray(quality).astype(int).ravel()
    if m.ndim != 2 or m.shape[1] != 2 or px.shape != m.shape or q.shape != (m.shape[0],):
        raise ValueError(f"need m_true (n, 2), pixels (n, 2) and quality (n,), got {m.shape}, {px.shape}, "
                         f"{np.shape(quality)}")
    keep_set = np.array(sorted(int(k) for k in keep), dtype=int)
    good_quality = np.isin(q, keep_set)
    finite = np.all(np.isfinite(m), axis=1) & np.all(np.isfinite(px), axis=1)
    sel = good_quality & finite
    idx = np.flatnonzero(sel).astype(np.int64)
    return Correspondences(m[sel].copy(), px[sel].copy(), idx, int(np.count_nonzero(~good_quality)),
                           int(np.count_nonzero(good_quality & ~finite)))


def calibrate_from_run(m_true: ArrayLike, pixels: ArrayLike, quality: ArrayLike,
                       keep: Iterable[int] = (TrackQuality.TRACKED,)) -> tuple[CalibrationResult, Correspondences]:
    """Kc by Eq. 2-15 from a static-point run: `build_correspondences`, then `calibrate`."""
    c = build_correspondences(m_true, pixels, quality, keep)
    return calibrate(c.m, c.pixels), c
