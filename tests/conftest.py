"""Suite-wide settings. Under pytest-xdist (`make test` runs the tests not marked realtime on two workers) each
worker keeps its libraries to one thread: two workers on two cores, not two pools of threads fighting for them.
The re-estimated Kc's calibration runs (``study.kc``) are cached in the clone's ignored out/, not the user's home,
shared by the workers and by subprocesses."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("RTP_CACHE_DIR", str(Path(__file__).resolve().parents[1] / "out" / "cache"))

if os.environ.get("PYTEST_XDIST_WORKER"):
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ.setdefault(name, "1")
    import cv2

    cv2.setNumThreads(1)
