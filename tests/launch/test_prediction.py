"""The convergence prediction a run prints before it starts: a set's motion converges, a crawling camera does
not, and a motion through the table plane is refused."""

from __future__ import annotations

import dataclasses

import pytest

from rt_pipeline.errors import ConfigError
from rt_pipeline.experiment.config import load_config
from rt_pipeline.launch.closed_form import predict_convergence


def _moving(linear_mps: tuple[float, float, float]):
    cfg = load_config("exp1_set1")
    return dataclasses.replace(cfg, camera_motion=dataclasses.replace(cfg.camera_motion, linear_mps=linear_mps))


def test_the_sets_motion_converges_within_the_run() -> None:
    p = predict_convergence(load_config("exp1_set1"))
    assert not p.too_slow and 0.0 < p.time_to_5cm_s < 1.0 and p.rate_per_s > 1.0
    assert p.initial_error_m > 0.5 and p.final_error_m < 0.05


def test_a_crawling_camera_makes_the_depth_too_weakly_observable() -> None:
    p = predict_convergence(_moving((0.003, 0.0, 0.0)))
    assert p.too_slow and p.time_to_5cm_s is None and p.rate_per_s is None
    assert "not within" in p.text() and "nan" not in p.text()


def test_a_camera_driven_through_the_table_is_refused() -> None:
    with pytest.raises(ConfigError, match="camera_motion"):
        predict_convergence(_moving((0.0, 0.0, 0.2)))  # 0.8 m above the table, 1.8 m in 9 s


def test_a_prediction_is_kept_on_disk_under_its_config(tmp_path, monkeypatch) -> None:
    from rt_pipeline.launch import closed_form

    monkeypatch.setenv("RTP_CACHE_DIR", str(tmp_path))
    cfg, other = load_config("exp1_set1"), _moving((0.02, 0.04, 0.0))
    predict_convergence.cache_clear()  # what earlier tests predicted was kept in another folder
    first = predict_convergence(cfg)
    predict_convergence.cache_clear()  # as a new command: only the disk holds it now

    def not_again(_cfg):
        raise AssertionError("predicted again")

    monkeypatch.setattr(closed_form, "_predict_convergence", not_again)
    assert predict_convergence(cfg) == first
    with pytest.raises(AssertionError, match="predicted again"):  # another config is not served the kept one
        predict_convergence(other)
    predict_convergence.cache_clear()
