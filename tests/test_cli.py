"""The ``rtp`` command, run for real: ``python -m rt_pipeline ...`` in a subprocess from the repo root."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
DEFAULTS = REPO / "configs" / "defaults.toml"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
SETS = ["exp1_set1", "exp1_set2", "exp1_set3", "exp1_set4", "exp2_set1", "exp2_set2", "exp2_set3"]
MATRIX_NAMES = ("A", "C", "D", "K", "Y", "E", "M", "N", "L", "P")


def rtp(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rt_pipeline", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, timeout=120, check=False)


def assert_usage_error(proc: subprocess.CompletedProcess[str], *words: str) -> str:
    """Exit status 2, exactly one line on stderr containing each word, no traceback."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert proc.stderr.endswith("\n")
    for word in words:
        assert word in lines[0], (word, lines[0])
    return lines[0]


# -- rtp design ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def design_exp1_set1(tmp_path_factory) -> tuple[subprocess.CompletedProcess[str], dict]:
    path = tmp_path_factory.mktemp("design") / "exp1_set1.json"
    proc = rtp("design", "exp1_set1", "--json", path)
    assert proc.returncode == 0, proc.stderr
    return proc, json.loads(path.read_text())


def test_design_prints_the_matrices(design_exp1_set1):
    proc, _ = design_exp1_set1
    out = proc.stdout
    assert "Traceback" not in proc.stderr
    for name in ("K", "Y", "E", "M", "N", "L", "P"):
        assert re.search(rf"^{name} = \[", out, re.MULTILINE), f"{name} missing from stdout"
    assert re.search(r"^eig\(N\)\s*=\s*(-?\d+\.\d+[+-]\d+\.\d+j(, )?){3}$", out, re.MULTILINE), out
    assert "Eq. 3-23" in out and "feasible" in out


def test_design_json_content(design_exp1_set1):
    _, d = design_exp1_set1
    assert d["feasible"] is True
    for key in MATRIX_NAMES:
        assert isinstance(d[key], list) and all(isinstance(row, list) for row in d[key]), key
        assert all(isinstance(v, float | int) for row in d[key] for v in row), key
    shapes = {"A": (3, 3), "C": (2, 3), "D": (3, 1), "K": (3, 2), "Y": (3, 2), "E": (3, 2), "M": (3, 3),
              "N": (3, 3), "L": (3, 2), "P": (3, 3)}
    m = {key: np.array(d[key], dtype=float) for key in MATRIX_NAMES}
    for key, shape in shapes.items():
        assert m[key].shape == shape, key
    assert isinstance(d["beta"], float) and d["beta"] == 0.02  # the set's configured beta
    assert isinstance(d["solver"], str) and d["solver"]
    assert isinstance(d["eig_N"], list) and len(d["eig_N"]) == 3
    assert all(isinstance(e, list) and len(e) == 2 for e in d["eig_N"]), d["eig_N"]
    eig = np.array([complex(re_, im) for re_, im in d["eig_N"]])
    # the structural identities of Eqs. 3-8 and 3-9, from the JSON matrices alone
    assert np.max(np.abs(m["M"] @ m["D"])) <= 1e-12
    assert np.max(np.abs(m["N"] @ m["M"] + m["L"] @ m["C"] - m["M"] @ m["A"])) <= 1e-12
    assert np.all(eig.real < 0)
    assert np.allclose(np.sort_complex(eig), np.sort_complex(np.linalg.eigvals(m["N"])), atol=1e-9)
    # P is a Lyapunov certificate: symmetric positive definite
    assert np.allclose(m["P"], m["P"].T, atol=1e-9)
    assert np.min(np.linalg.eigvalsh((m["P"] + m["P"].T) / 2)) > 0
    # nominal A of exp1_set1 from its velocities [0.010, 0.050, 0], wz = -0.05 (Chapter 6)
    assert np.allclose(m["A"], [[0.0, -0.05, -0.01], [0.05, 0.0, -0.05], [0.0, 0.0, 0.0]])
    assert np.array_equal(m["C"], [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    assert np.array_equal(m["D"], [[1.0], [0.0], [0.0]])
    assert d["beta"] < d["max_feasible_beta"]


def test_design_thesis_A_feasible_at_half():
    proc = rtp("design", "exp1_set1", "--a", "thesis", "--beta", "0.5")
    assert proc.returncode == 0, proc.stderr
    assert "feasible" in proc.stdout
    assert re.search(r"beta = 0\.5\b", proc.stdout)
    assert re.search(r"^A = \[\s+0\.0000\s+-0\.0500\s+-0\.3000 \]", proc.stdout, re.MULTILINE), proc.stdout


def test_design_json_eig_N_pairs_with_real_eigenvalues(tmp_path):
    path = tmp_path / "thesis.json"
    proc = rtp("design", "exp1_set1", "--a", "thesis", "--beta", "0.5", "--json", path)
    assert proc.returncode == 0, proc.stderr
    d = json.loads(path.read_text())
    assert all(isinstance(e, list) and len(e) == 2 for e in d["eig_N"]), d["eig_N"]


def test_design_infeasible_beta(tmp_path):
    path = tmp_path / "infeasible.json"
    proc = rtp("design", "exp1_set1", "--beta", "1.0", "--json", path)
    line = assert_usage_error(proc, "Eq. 3-23", "largest feasible beta", "exp1_set1")
    best = float(re.search(r"largest feasible beta = ([0-9.eE+-]+)", line).group(1))
    assert 0.02 < best < 1.0  # the configured 0.02 is feasible, 1.0 is not
    d = json.loads(path.read_text())
    assert d["feasible"] is False and d["max_feasible_beta"] == pytest.approx(best, rel=1e-3)


RANK_CONFIG = """\
base = "{base}"

[experiment]
id = "rank_test"
title = "vcy = 0 with D = e1"

[camera_motion]
linear_mps = [0.02, 0.0, 0.0]
angular_radps = [0.0, 0.0, -0.05]
"""


def test_design_rank_condition_failure(tmp_path):
    path = tmp_path / "rank.toml"
    path.write_text(RANK_CONFIG.format(base=DEFAULTS.as_posix()))  # an absolute base path
    proc = rtp("design", path)
    assert_usage_error(proc, "Eq. 3-21", "rank_test")


def test_design_malformed_config(tmp_path):
    path = tmp_path / "malformed.toml"
    path.write_text(RANK_CONFIG.format(base=DEFAULTS.as_posix()) + "gain_typo = 3\n")
    proc = rtp("design", path)
    assert_usage_error(proc, "malformed.toml", "camera_motion.gain_typo", "unknown key")


def test_design_missing_config_file(tmp_path):
    assert_usage_error(rtp("design", tmp_path / "absent.toml"), "absent.toml")


@pytest.mark.parametrize("args", [
    ("design", "exp1_set1", "--no-such-option"),
    ("design", "exp1_set1", "--beta", "-1"),
    ("design", "exp1_set1", "--beta", "abc"),
    ("design", "exp1_set1", "--beta", "nan"),
    ("design", "exp1_set1", "--a", "other"),
    ("design",),
    ("simulate", "exp1_set1", "--seed", "x"),
    ("frobnicate",),
    (),
], ids=["unknown-option", "beta-negative", "beta-abc", "beta-nan", "bad-a", "missing-config", "bad-seed",
        "unknown-command", "no-command"])
def test_bad_command_line(args):
    assert_usage_error(rtp(*args), "error")


# -- rtp calibrate -------------------------------------------------------------------------------------------
TRUE_KC = np.array([[552.0, 0.0, 304.0], [0.0, 737.5, 331.5]])


def write_correspondences(path: Path, n: int = 200, noise_px: float = 0.5, seed: int = 7) -> None:
    rng = np.random.default_rng(seed)
    m = np.column_stack([rng.uniform(-0.5, 0.55, n), rng.uniform(-0.45, 0.2, n)])
    pixels = (TRUE_KC @ np.column_stack([m, np.ones(n)]).T).T + noise_px * rng.standard_normal((n, 2))
    lines = ["m1,m2,u,v"] + [",".join(repr(float(x)) for x in row) for row in np.column_stack([m, pixels])]
    path.write_text("\n".join(lines) + "\n")


def test_calibrate(tmp_path):
    csv_path, json_path = tmp_path / "corr.csv", tmp_path / "kc.json"
    write_correspondences(csv_path)
    proc = rtp("calibrate", csv_path, "--json", json_path)
    assert proc.returncode == 0, proc.stderr
    assert "200 correspondences" in proc.stdout
    d = json.loads(json_path.read_text())
    K = np.array(d["K_c"])
    assert K.shape == (3, 3)
    assert abs(K[0, 0] - 552.0) < 1.0
    assert abs(K[1, 1] - 737.5) < 1.0
    assert abs(K[0, 2] - 304.0) < 1.0
    assert abs(K[1, 2] - 331.5) < 1.0
    assert K[0, 1] == K[1, 0] == K[2, 0] == K[2, 1] == 0.0 and K[2, 2] == 1.0
    assert 0.3 < d["residual_rms_px"] < 1.2
    assert d["n"] == 200
    assert np.allclose(d["theta"], [K[0, 0], K[1, 1], K[0, 2], K[1, 2]])


@pytest.mark.parametrize("case", ["missing-column", "non-numeric", "one-row", "missing-file", "degenerate",
                                  "empty", "non-finite"])
def test_calibrate_bad_csv(tmp_path, case):
    path = tmp_path / f"{case}.csv"
    if case == "missing-column":
        path.write_text("m1,m2,u\n0.1,0.2,300\n0.2,0.1,310\n")
    elif case == "non-numeric":
        path.write_text("m1,m2,u,v\n0.1,0.2,300,400\n0.2,abc,310,390\n0.3,0.0,320,330\n")
    elif case == "one-row":
        path.write_text("m1,m2,u,v\n0.1,0.2,300,400\n")
    elif case == "degenerate":  # all m1 equal: f and cx cannot be separated
        path.write_text("m1,m2,u,v\n0.1,0.2,300,400\n0.1,0.1,300,390\n0.1,0.0,300,330\n")
    elif case == "empty":
        path.write_text("")
    elif case == "non-finite":
        path.write_text("m1,m2,u,v\n0.1,0.2,300,400\n0.2,inf,310,390\n0.3,0.0,320,330\n")
    proc = rtp("calibrate", path)
    assert_usage_error(proc, str(path))


# -- rtp simulate --------------------------------------------------------------------------------------------
def test_simulate_ideal_json(tmp_path):
    path = tmp_path / "run.json"
    proc = rtp("simulate", "exp1_set1", "--ideal", "--json", path, "--no-plot")
    assert proc.returncode == 0, proc.stderr
    d = json.loads(path.read_text())
    assert set(d["rms_m"]) == {"x", "y", "z"}
    assert all(isinstance(d["rms_m"][k], float) for k in "xyz")
    assert all(0.0 <= d["rms_m"][k] < 0.2 for k in "xyz")
    assert "time_to_5cm_s" in d
    assert isinstance(d["time_to_5cm_s"], float) and 0.0 <= d["time_to_5cm_s"] <= 9.0
    assert d["ideal"] is True and d["pixel_noise_px"] == 0.0
    assert d["figure"] is None
    assert d["experiment"] == "exp1_set1"
    assert d["final_error_m"] < d["initial_error_m"]
    assert list(tmp_path.iterdir()) == [path]  # --no-plot: no figure written


def test_simulate_writes_png(tmp_path):
    out = tmp_path / "figs"
    proc = rtp("simulate", "exp1_set1", "--out", out)
    assert proc.returncode == 0, proc.stderr
    pngs = list(out.glob("*.png"))
    assert len(pngs) == 1, list(out.iterdir()) if out.exists() else "no output dir"
    assert pngs[0].read_bytes()[:8] == PNG_SIGNATURE
    assert str(pngs[0]) in proc.stdout


def test_simulate_runs_the_estimator_named(tmp_path):
    rms = {}
    for name in ("lmi", "riccati", "ekf"):
        path = tmp_path / f"{name}.json"
        proc = rtp("simulate", "exp1_set1", "--estimator", name, "--duration", "4", "--json", path)
        assert proc.returncode == 0, proc.stderr
        d = json.loads(path.read_text())
        assert d["estimator"] == name and f"estimator: {name}" in proc.stdout
        rms[name] = tuple(d["rms_m"].values())
    assert len(set(rms.values())) == 3  # three estimators, three results on the same measurements
    assert_usage_error(rtp("simulate", "exp1_set1", "--estimator", "ekf", "--beta", "0.01"), "--beta", "ekf")


def test_simulate_bad_config(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(RANK_CONFIG.format(base=DEFAULTS.as_posix()).replace('id = "rank_test"', "id = 3"))
    assert_usage_error(rtp("simulate", path, "--no-plot"), "bad.toml", "experiment.id")


# -- rtp list ------------------------------------------------------------------------------------------------
def test_list():
    proc = rtp("list")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == 7, proc.stdout
    assert [line.split()[0] for line in lines] == SETS


def test_design_config_with_huge_integer(tmp_path):
    path = tmp_path / "huge.toml"
    text = RANK_CONFIG.format(base=DEFAULTS.as_posix()).replace('id = "rank_test"',
                                                                'id = "rank_test"\nduration_s = 1' + "0" * 400)
    path.write_text(text)
    assert_usage_error(rtp("design", path), "huge.toml", "experiment.duration_s")
