"""`rtp compare`: every estimator on the same recording, a table and a figure per set beside the thesis, and an
estimator that cannot be built for a set says why in its row."""

from __future__ import annotations

from rt_pipeline.cli import main


def test_compare_writes_a_table_and_a_figure(tmp_path):
    code = main(["compare", "--estimators", "lmi,scheduled,riccati,ekf", "--sets", "exp1_set1,exp1_set4",
                 "--seeds", "1", "--duration", "4", "--out", str(tmp_path), "--quiet"])
    assert code == 0
    text = (tmp_path / "estimators.md").read_text()
    for name in ("lmi", "scheduled", "riccati", "ekf", "thesis (Tables 5-3/5-4)"):
        assert f"| {name} |" in text
    assert "| scheduled | scheduled: no common Lyapunov matrix" in text.split("## exp1_set4")[1]
    assert (tmp_path / "exp1_set1_estimators.png").stat().st_size > 10_000
    assert "K_c: re-estimated (Eq. 2-15) from a calibration run (exp1_set1, seed 0" in text  # the thesis's way
    assert not list(tmp_path.glob("*.mcap"))  # recordings are not kept
    assert "## Goals: riccati (the default)" in text and "| exp1_set1 |" in text.split("## Goals")[1]


def test_an_unknown_estimator_is_one_line_naming_the_known(capsys):
    assert main(["compare", "--estimators", "lmi,annealed", "--out", "/nonexistent"]) == 2
    err = capsys.readouterr().err
    assert "unknown estimator 'annealed'" in err and "riccati" in err and err.count("\n") == 1
