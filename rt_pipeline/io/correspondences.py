"""Calibration correspondences as CSV: columns m1, m2 (normalised coordinates) and u, v (pixels), the file that
``rtp calibrate`` reads.

Extra columns (``frame``, and ``t_s`` when frame times are given) are written after the four required ones;
the reader ignores them. Numbers are written with 17 significant digits (lossless for float64).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from rt_pipeline.core.vision.calibration_data import Correspondences
from rt_pipeline.errors import UserError

COLUMNS = ("m1", "m2", "u", "v")


def write_correspondences_csv(path: str | Path, correspondences: Correspondences,
                              frame_times_s: ArrayLike | None = None) -> Path:
    """Write ``correspondences`` to ``path`` (parent folders are created); returns the path.

    ``frame_times_s``: optional times of all frames of the run (indexed by ``correspondences.frame_index``).
    """
    target = Path(path)
    c = correspondences
    times = None
    if frame_times_s is not None:
        all_t = np.asarray(frame_times_s, dtype=float).ravel()
        if c.n and c.frame_index.max() >= all_t.size:
            raise ValueError(f"frame_times_s has {all_t.size} entries but frame index {c.frame_index.max()} is used")
        times = all_t[c.frame_index]
    target.parent.mkdir(parents=True, exist_ok=True)
    header = [*COLUMNS, "frame"] + (["t_s"] if times is not None else [])
    with target.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        for k in range(c.n):
            row = [f"{c.m[k, 0]:.17g}", f"{c.m[k, 1]:.17g}", f"{c.pixels[k, 0]:.17g}", f"{c.pixels[k, 1]:.17g}",
                   str(int(c.frame_index[k]))]
            if times is not None:
                row.append(f"{times[k]:.17g}")
            writer.writerow(row)
    return target


def read_correspondences(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Columns m1, m2, u, v of a CSV file (header required; other columns ignored): (m, pixels), each n x 2.
    ``UserError`` naming the file and line for anything else."""
    try:
        fh = open(path, newline="")  # noqa: SIM115 - closed below, errors reported in one line
    except OSError as exc:
        raise UserError(f"{path}: cannot open: {exc.strerror}") from None
    with fh:
        try:
            reader = csv.DictReader(fh)
            header = reader.fieldnames or []
            missing = [c for c in ("m1", "m2", "u", "v") if c not in header]
            if missing:
                raise UserError(f"{path}: missing column(s) {', '.join(missing)} (need m1, m2, u, v; "
                                f"found {', '.join(header) or 'no header'})")
            rows = []
            for line, row in enumerate(reader, start=2):
                try:
                    values = [float(row[c]) for c in ("m1", "m2", "u", "v")]
                except (TypeError, ValueError):
                    raise UserError(f"{path}: line {line}: m1, m2, u, v must be numbers, "
                                    f"got {[row.get(c) for c in ('m1', 'm2', 'u', 'v')]}") from None
                if not all(math.isfinite(v) for v in values):
                    raise UserError(f"{path}: line {line}: non-finite value {values}")
                rows.append(values)
        except UnicodeDecodeError:
            raise UserError(f"{path}: not a text CSV file") from None
    if len(rows) < 2:
        raise UserError(f"{path}: need at least 2 correspondences, found {len(rows)}")
    data = np.array(rows)
    return data[:, :2], data[:, 2:]
