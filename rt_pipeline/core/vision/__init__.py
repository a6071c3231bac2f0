"""Vision: marker tracking (KLT) and least-squares camera calibration (Eq. 2-15)."""
