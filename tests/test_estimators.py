"""`rtp reproduce --estimators`: every estimator on the same recording; the EKF and the UIO variants are built
from the config alone, and an estimator that cannot be built for a set says why in the table."""

from __future__ import annotations

import pytest

from rt_pipeline.cli import main
from rt_pipeline.config import load_config
from rt_pipeline.estimators import EstimatorUnavailableError, make_estimator


@pytest.mark.parametrize("kind", ["thesis", "lmi", "scheduled", "riccati", "ekf"])
def test_every_estimator_has_the_observer_interface(kind):
    est = make_estimator(load_config("exp1_set1"), kind)
    est.reset(0.0, (0.01, 0.02), 1.0 / 1.4)
    assert est.update(1.0 / 30.0, (0.0101, 0.0205), (0.0, 0.05, 0.0, 0.0, 0.0, -0.07)) >= 0
    assert len(est.position) == 3 and len(est.x_hat) == 3


def test_a_set_without_a_common_lyapunov_matrix_is_reported():
    with pytest.raises(EstimatorUnavailableError, match="common Lyapunov"):
        make_estimator(load_config("exp1_set4"), "scheduled")


def test_reproduce_estimators_writes_a_table_and_a_figure(tmp_path):
    code = main(["reproduce", "--estimators", "lmi,scheduled,riccati,ekf", "--sets", "exp1_set1",
                 "--seeds", "1", "--duration", "4", "--out", str(tmp_path), "--quiet"])
    assert code == 0
    text = (tmp_path / "estimators.md").read_text()
    for kind in ("lmi", "scheduled", "riccati", "ekf", "thesis (Tables 5-3/5-4)"):
        assert f"| {kind} |" in text
    assert (tmp_path / "exp1_set1_estimators.png").stat().st_size > 10_000
    assert "Kc re-estimated by Eq. 2-15 from exp1_set1" in text  # the thesis's procedure, by default
    assert not list(tmp_path.glob("*.mcap"))  # recordings are not kept
    assert "## Goals: riccati (the default)" in text and "| exp1_set1 |" in text.split("## Goals")[1]


def test_the_workstation_runs_the_configured_estimator():
    import dataclasses

    from rt_pipeline.core.ekf import ExtendedKalmanFilter
    from rt_pipeline.experiment import make_gains
    from rt_pipeline.launch import run_lockstep

    cfg = load_config("exp1_set1")
    cfg = dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=3.0),
                              observer=dataclasses.replace(cfg.observer, estimator="ekf"))
    result = run_lockstep(cfg, make_gains(cfg, find_max_beta=False).matrices, seed=1)
    assert isinstance(result.workstation.observer, ExtendedKalmanFilter)
    assert result.workstation.counters.tracked == 91 and result.workstation.counters.observer_errors == 0


def test_gains_asked_for_by_name_mean_the_uio_with_them():
    import argparse

    from rt_pipeline.cli import _load_with_overrides

    cfg = _load_with_overrides(argparse.Namespace(config="exp1_set1", duration=None, gains="thesis"))
    assert (cfg.observer.estimator, cfg.observer.gains) == ("uio", "thesis")
    default = _load_with_overrides(argparse.Namespace(config="exp1_set1", duration=None, gains=None))
    assert default.observer.estimator == "riccati"
