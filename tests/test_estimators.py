"""`rtp reproduce --estimators`: every estimator on the same recording; the EKF and the UIO variants are built
from the config alone, and an estimator that cannot be built for a set says why in the table."""

from __future__ import annotations

import numpy as np
import pytest

from rt_pipeline.cli import main
from rt_pipeline.config import load_config
from rt_pipeline.estimators import EstimatorUnavailableError, make_estimator


@pytest.mark.parametrize("kind", ["thesis", "lmi", "noise_aware", "annealed", "scheduled", "riccati", "ekf"])
def test_every_estimator_has_the_observer_interface(kind):
    est = make_estimator(load_config("exp1_set1"), kind)
    est.reset(0.0, (0.01, 0.02), 1.0 / 1.4)
    assert est.update(1.0 / 30.0, (0.0101, 0.0205), (0.0, 0.05, 0.0, 0.0, 0.0, -0.07)) >= 0
    assert len(est.position) == 3 and len(est.x_hat) == 3


def test_a_set_without_a_common_lyapunov_matrix_is_reported():
    with pytest.raises(EstimatorUnavailableError, match="common Lyapunov"):
        make_estimator(load_config("exp1_set4"), "scheduled")


def test_reproduce_estimators_writes_a_table_and_a_figure(tmp_path):
    code = main(["reproduce", "--estimators", "lmi,annealed,scheduled,riccati,ekf", "--sets", "exp1_set1",
                 "--seeds", "1", "--duration", "4", "--out", str(tmp_path), "--quiet"])
    assert code == 0
    text = (tmp_path / "estimators.md").read_text()
    for kind in ("lmi", "annealed", "scheduled", "riccati", "ekf", "thesis (Tables 5-3/5-4)"):
        assert f"| {kind} |" in text
    assert "annealed: rates 3, 1.88" in text and "V non-increasing at every switch" in text  # its certificate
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


def test_predicted_rms_is_the_windowed_transient_plus_the_noise():
    from rt_pipeline.estimators import predicted_rms_m

    e0, settle, end, k_noise, k_depth = 0.6, 3.0, 9.0, 0.05, 2.0
    for alpha in (0.2, 0.5, 1.3):
        t = np.linspace(settle, end, 200_001)
        transient = np.mean((e0 * np.exp(-k_depth * alpha * t)) ** 2)  # the mean square over the window
        expected = np.sqrt(transient + (k_noise * alpha) ** 2)
        assert predicted_rms_m(alpha, k_noise, k_depth, e0, settle, end) == pytest.approx(expected, rel=1e-4)
    assert predicted_rms_m(0.7, 0.03, 2.0, 0.0, settle, end) == pytest.approx(0.021)  # no initial error: noise
    # the trade-off has one interior minimum: slow rates leave the transient, fast ones amplify the noise
    alphas = np.geomspace(0.05, 5.0, 300)
    pred = np.array([predicted_rms_m(a, k_noise, k_depth, e0, settle, end) for a in alphas])
    i = int(np.argmin(pred))
    assert 0 < i < len(alphas) - 1
    assert np.all(np.diff(pred[: i + 1]) <= 0) and np.all(np.diff(pred[i:]) >= 0)


def test_the_noise_aware_rate_minimises_the_predicted_rms():
    from rt_pipeline.estimators import noise_aware_choice, predicted_rms_m

    cfg = load_config("exp2_set1")
    c = noise_aware_choice(cfg)
    a = c["decay_rate"]
    slopes = (c["noise_m"] / a, c["depth_rate"] / a)
    best = c["predicted_rms_m"]
    assert best == pytest.approx(predicted_rms_m(a, *slopes, c["initial_error_m"], 3.0, 9.0))
    for other in (0.5 * a, 2.0 * a):  # on the model the design measured, the rate is the minimum
        assert predicted_rms_m(other, *slopes, c["initial_error_m"], 3.0, 9.0) > best
    assert c["initial_error_m"] == pytest.approx(0.6, abs=0.05)  # 0.8 m true depth against the 1.4 m guess


def test_a_designed_ladder_is_stored_once_and_read_back_exactly(tmp_path, monkeypatch):
    import dataclasses

    from rt_pipeline import estimators

    monkeypatch.setenv("RTP_DESIGN_CACHE", str(tmp_path))
    cfg = load_config("exp1_set2")
    key = estimators._design_key(cfg)
    estimators._ANNEALED_CACHE.pop(key, None)
    assert estimators.load_designed_ladder(key) is None
    designed = estimators._annealed_gains(cfg)
    files = list(tmp_path.glob("annealed-*.npz"))
    assert len(files) == 1
    stored = estimators.load_designed_ladder(key)
    assert stored.rates == designed.rates and stored.switch_times_s == designed.switch_times_s
    for a, b in zip(stored.matrices, designed.matrices, strict=True):
        assert all(np.array_equal(getattr(a, f), getattr(b, f)) for f in estimators._LADDER_FIELDS)
    assert all(np.array_equal(a, b) for a, b in zip(stored.P, designed.P, strict=True))
    # another config is another file; "off" keeps nothing
    other = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, pixel_noise_px=0.5))
    assert estimators._ladder_file(estimators._design_key(other)) != files[0]
    monkeypatch.setenv("RTP_DESIGN_CACHE", "off")
    assert estimators.design_cache_dir() is None and estimators.load_designed_ladder(key) is None
    files[0].write_bytes(b"not an npz")  # a damaged file is designed afresh, not an error
    monkeypatch.setenv("RTP_DESIGN_CACHE", str(tmp_path))
    assert estimators.load_designed_ladder(key) is None


def test_in_the_uub_case_the_camera_s_slower_axis_is_decoupled():
    import dataclasses

    from rt_pipeline.core.riccati_uio import decoupled_channels
    from rt_pipeline.estimators import decoupled_D

    uub = load_config("exp2_set3")  # the target circles: both image axes move; v_cx = 0.025 > v_cy = 0.012
    assert uub.observer.uub and uub.observer.D == ((1.0,), (0.0,), (0.0,))
    assert decoupled_D(uub) == ((0.0,), (1.0,), (0.0,))
    assert decoupled_channels(make_estimator(uub, "riccati").matrices.D) == (0, 1)  # depth through x
    assert make_estimator(uub, "ekf").options.q_target[:2] == (0.0, pytest.approx((0.2 / 3) ** 2))
    as_D = dataclasses.replace(uub, observer=dataclasses.replace(uub.observer, uub_decoupling="D"))
    assert decoupled_D(as_D) == uub.observer.D
    slower_x = dataclasses.replace(uub, camera_motion=dataclasses.replace(uub.camera_motion,
                                                                          linear_mps=(0.01, -0.02, 0.0)))
    assert decoupled_D(slower_x) == ((1.0,), (0.0,), (0.0,))
    for name in ("exp1_set1", "exp1_set4", "exp2_set1", "exp2_set2"):  # not UUB: D as configured
        cfg = load_config(name)
        assert decoupled_D(cfg) == cfg.observer.D


def test_the_goal_summary_judges_the_default_against_the_thesis_and_the_ekf():
    from rt_pipeline.config import list_experiments
    from rt_pipeline.estimators import THESIS_AVERAGES_M, goal_summary

    sets = list_experiments()
    rows = {}
    for name in sets:
        thesis = np.array(load_config(name).thesis.rms_m)
        rows[(name, "riccati")] = [{"rms": 0.5 * thesis, "t5": 0.5}, {"rms": 0.7 * thesis, "t5": 1.0}]
        rows[(name, "ekf")] = [{"rms": 0.6 * thesis / 1.4, "t5": 0.2}] * 2  # the default at 1.4x the EKF
    rows[("exp2_set1", "ekf")] = [{"rms": 0.6 * np.array(load_config("exp2_set1").thesis.rms_m) / 2.0, "t5": 0.2}]
    rows[("exp2_set3", "riccati")][0] = {"rms": 1.9 * np.array(load_config("exp2_set3").thesis.rms_m), "t5": 3.5}
    text = "\n".join(goal_summary(sets, rows))
    assert "## Goals: riccati (the default)" in text
    assert "at most the thesis's RMS: 18 of 21 set-axis pairs" in text  # exp2_set3: 1.3x the thesis on each axis
    assert "| exp2_set3 | no / no / no |" in text
    assert "within 1.5x of the EKF's RMS: 15 of 21 set-axis pairs; not exp2_set1 x (2.00)" in text
    assert "exp2_set3 x (" in text and "to 5 cm within 2 s: 6 of 7 sets" in text
    # all axes together: |e| RMS = the root of the summed per-axis mean squares; exp2_set1 at 2x, exp2_set3 below
    assert "RMS of abs(e) (the position error, all axes together): 5 of 7 sets; not exp2_set1 (2.00), exp2_set3" in text
    exp1 = 0.6 * np.mean([load_config(n).thesis.rms_m for n in sets if n.startswith("exp1")], axis=0)
    verdict = "beaten on every axis" if np.all(exp1 < THESIS_AVERAGES_M["exp1"]) else "not beaten on every axis"
    assert f"exp1 averages: {' / '.join(f'{1000 * v:.2f}' for v in exp1)} mm" in text and verdict in text
    assert goal_summary(sets, {k: v for k, v in rows.items() if k[1] != "ekf"}) == []  # no EKF: no judgement
    assert "exp2 averages: not judged" in "\n".join(goal_summary(["exp1_set1"], rows))
