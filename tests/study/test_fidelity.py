"""Real-time fidelity: ratios of a real-time run's errors to lockstep's, and whether they meet their goals."""

from __future__ import annotations

import math

import pytest

from rt_pipeline.study.fidelity import RMS_GOAL, VELOCITY_GOAL, compare_summaries, fidelity_text


def _summary(v: float, x: float, y: float, z: float) -> dict:
    return {"seed": 4, "velocity_rms_mps": v, "rms_m": {"x": x, "y": y, "z": z}}


def test_ratios_and_goals():
    f = compare_summaries(_summary(0.006, 0.002, 0.013, 0.004), _summary(0.004, 0.002, 0.010, 0.004))
    assert f["velocity_rms"]["ratio"] == pytest.approx(1.5) and f["rms"]["y"]["ratio"] == pytest.approx(1.3)
    assert f["met"]  # both at their goals exactly
    worse = compare_summaries(_summary(0.0061, 0.002, 0.010, 0.004), _summary(0.004, 0.002, 0.010, 0.004))
    assert worse["velocity_rms"]["ratio"] > VELOCITY_GOAL and not worse["met"]
    axis = compare_summaries(_summary(0.004, 0.002, 0.014, 0.004), _summary(0.004, 0.002, 0.010, 0.004))
    assert axis["rms"]["y"]["ratio"] > RMS_GOAL and not axis["met"]
    text = fidelity_text(f)
    assert "6.00 mm/s RMS against 4.00" in text and "y 13.0 mm against 10.0 (1.30x)" in text


def test_a_zero_or_missing_lockstep_figure_gives_no_ratio_and_no_pass():
    f = compare_summaries(_summary(0.004, 0.002, 0.01, 0.004), _summary(0.0, 0.002, math.nan, 0.004))
    assert math.isnan(f["velocity_rms"]["ratio"]) and math.isnan(f["rms"]["y"]["ratio"]) and not f["met"]
