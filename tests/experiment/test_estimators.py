"""The estimator factory: every name of the one vocabulary builds an estimator from the config alone, each with
the interface the workstation runs, and one that cannot be built for a set says why."""

from __future__ import annotations

import dataclasses

import pytest

from rt_pipeline import cli
from rt_pipeline.core.observers.ekf import ExtendedKalmanFilter
from rt_pipeline.core.observers.interface import Estimator, ObserverStatus
from rt_pipeline.core.observers.riccati import RiccatiGains
from rt_pipeline.core.observers.scheduled import ScheduledGains
from rt_pipeline.core.observers.uio import ConstantGains, UnknownInputObserver
from rt_pipeline.errors import EstimatorUnavailableError, UserError
from rt_pipeline.experiment.config import CONFIG_DIR, ESTIMATORS, load_config
from rt_pipeline.experiment.estimators import make_estimator
from rt_pipeline.launch.lockstep import run_lockstep

GAINS = {"thesis": ConstantGains, "lmi": ConstantGains, "scheduled": ScheduledGains, "riccati": RiccatiGains}


@pytest.mark.parametrize("name", ESTIMATORS)
def test_every_estimator_has_the_one_interface(name):
    est = make_estimator(load_config("exp1_set1"), name)
    assert isinstance(est, Estimator)
    assert est.update(0.1, (0.01, 0.02), (0.0,) * 6) == ObserverStatus.NOT_INITIALISED
    est.reset(0.0, (0.01, 0.02), 1.0 / 1.4)
    assert est.update(1.0 / 30.0, (0.0101, 0.0205), (0.0, 0.05, 0.0, 0.0, 0.0, -0.07)) >= 0
    assert len(est.position) == 3 and len(est.x_hat) == 3 and est.last_update_ns > 0
    if name == "ekf":
        assert isinstance(est, ExtendedKalmanFilter)
    else:  # the UIO of Eq. 3-5, its gains from a policy
        assert isinstance(est, UnknownInputObserver) and isinstance(est.gains, GAINS[name])


def test_thesis_and_lmi_are_the_printed_and_the_designed_gains():
    cfg = load_config("exp1_set1")
    thesis, lmi = make_estimator(cfg, "thesis"), make_estimator(cfg, "lmi")
    assert (thesis.matrices.K == cfg.thesis.K).all() and (thesis.matrices.Y == cfg.thesis.Y).all()
    assert not (lmi.matrices.K == thesis.matrices.K).all()


def test_the_config_names_the_default():
    cfg = load_config("exp2_set1")
    assert cfg.observer.estimator == "riccati"
    assert isinstance(make_estimator(cfg).gains, RiccatiGains)
    other = dataclasses.replace(cfg, observer=dataclasses.replace(cfg.observer, estimator="ekf"))
    assert isinstance(make_estimator(other), ExtendedKalmanFilter)


def test_a_set_without_a_common_lyapunov_matrix_is_reported():
    with pytest.raises(EstimatorUnavailableError, match="common Lyapunov"):
        make_estimator(load_config("exp1_set4"), "scheduled")
    assert issubclass(EstimatorUnavailableError, UserError)  # the CLI says it in one line


def test_the_workstation_runs_the_configured_estimator():
    cfg = load_config("exp1_set1")
    cfg = dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=3.0),
                              observer=dataclasses.replace(cfg.observer, estimator="ekf"))
    result = run_lockstep(cfg, seed=1)
    assert isinstance(result.workstation.estimator, ExtendedKalmanFilter)
    assert result.workstation.counters.tracked == 91 and result.workstation.counters.observer_errors == 0


def _zero_mean_motion(tmp_path):
    """exp1_set3 with a camera twist of zero mean (a sinusoid about rest): the LMI design's rank check fails."""
    config = tmp_path / "zero_mean.toml"
    config.write_text(f'base = "{CONFIG_DIR / "exp1_set3.toml"}"\n[camera_motion]\nlinear_mps = [0.0, 0.0, 0.0]\n'
                      'angular_radps = [0.0, 0.0, 0.0]\nlinear_amplitude_mps = [0.04, 0.02, 0.0]\n'
                      'figure_linear_range_mps = []\nfigure_angular_range_radps = []\n')
    return config


@pytest.mark.parametrize("name", ["riccati", "ekf"])
def test_a_zero_mean_motion_runs_with_an_estimator_that_designs_nothing(name, tmp_path, capsys):
    config = _zero_mean_motion(tmp_path)
    assert cli.main(["run", str(config), "--mode", "lockstep", "--duration", "2", "--estimator", name,
                     "--out", str(tmp_path / "out")]) in (0, 3)
    assert f"estimator {name}" in capsys.readouterr().out


def test_a_zero_mean_motion_is_refused_by_the_lmi_design_in_one_line(tmp_path, capsys):
    config = _zero_mean_motion(tmp_path)
    assert cli.main(["simulate", str(config), "--estimator", "lmi"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rank condition" in err[0]
