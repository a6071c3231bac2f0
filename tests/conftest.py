"""Suite-wide settings. The design cache lives in out/. Under pytest-xdist (`make test` runs the tests not
marked realtime on two workers) each worker keeps its libraries to one thread: two workers on two cores, not
two pools of threads fighting for them."""

from __future__ import annotations

import os
from pathlib import Path

# the annealed UIO's ladders (8-9 s of design each) are kept for the suite, its workers and the processes its
# tests start, in out/ (ignored by git); the file names carry a hash of the design code, so nothing goes stale
os.environ.setdefault("RTP_DESIGN_CACHE", str(Path(__file__).resolve().parents[1] / "out" / "design-cache"))

if os.environ.get("PYTEST_XDIST_WORKER"):
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ.setdefault(name, "1")
    import cv2

    cv2.setNumThreads(1)
