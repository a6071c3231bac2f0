"""Pure maths, no I/O, no clock: the perspective model (model), observer gain design (design), the observers
themselves (observers), marker tracking and camera calibration (vision), error metrics."""
