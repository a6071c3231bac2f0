"""rt_pipeline.experiment.config: the shipped experiment files, the thesis numbers they carry, and the loader's
errors."""

from __future__ import annotations

import dataclasses
import math
import re
import shutil
import tempfile
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rt_pipeline.errors import ConfigError
from rt_pipeline.experiment.config import CONFIG_DIR, ExperimentConfig, list_experiments, load_config

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs"
DEFAULTS = CONFIGS / "defaults.toml"
THESIS_DATA = REPO / "tests" / "data" / "thesis_tables.toml"
SETS = ["exp1_set1", "exp1_set2", "exp1_set3", "exp1_set4", "exp2_set1", "exp2_set2", "exp2_set3"]
CONSTANT_SETS = ["exp1_set1", "exp1_set2", "exp2_set1"]


# -- a minimal TOML writer (tomli_w is not a dependency) ----------------------------------------------------
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def toml_string(s: str) -> str:
    out = ['"']
    for ch in s:
        code = ord(ch)
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif code < 0x20 or code == 0x7F:
            out.append(f"\\u{code:04X}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def toml_key(key: str) -> str:
    return key if _BARE_KEY.match(key) else toml_string(key)


def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def toml_dumps(doc: dict) -> str:
    """Top-level non-table keys first, then one [table] per dict (nested dicts become inline tables)."""
    lines = [f"{toml_key(k)} = {toml_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"[{toml_key(k)}]")
            lines.extend(f"{toml_key(kk)} = {toml_value(vv)}" for kk, vv in v.items())
    return "\n".join(lines) + "\n"


def merged_dict(name: str) -> dict:
    """The set's file over defaults.toml, section by section, without the ``base`` key."""
    with (CONFIGS / f"{name}.toml").open("rb") as fh:
        own = tomllib.load(fh)
    base = own.pop("base")
    with (CONFIGS / base).open("rb") as fh:
        merged = tomllib.load(fh)
    for section, table in own.items():
        merged.setdefault(section, {}).update(table)
    return merged


def assert_one_line(err: ConfigError) -> str:
    text = str(err)
    assert text, "empty ConfigError message"
    assert "\n" not in text and "\r" not in text, f"ConfigError message is not one line: {text!r}"
    return text


# -- shipped configs ----------------------------------------------------------------------------------------
def test_list_experiments_is_the_seven_sets():
    assert list_experiments() == SETS
    assert CONFIG_DIR.resolve() == CONFIGS


@pytest.mark.parametrize("name", SETS)
def test_shipped_config_loads_by_name_and_path(name):
    by_name = load_config(name)
    by_path = load_config(CONFIGS / f"{name}.toml")
    by_str = load_config(str(CONFIGS / f"{name}.toml"))
    assert isinstance(by_name, ExperimentConfig)
    assert by_name.experiment.id == name
    assert Path(by_name.source).resolve() == (CONFIGS / f"{name}.toml").resolve()
    # same content whichever way it was named
    for f in dataclasses.fields(ExperimentConfig):
        if f.name != "source":
            assert getattr(by_name, f.name) == getattr(by_path, f.name) == getattr(by_str, f.name), f.name
    assert by_name.thesis is not None


@pytest.mark.parametrize("name", SETS)
def test_config_values_are_frozen(name):
    cfg = load_config(name)
    sections = [cfg, *(getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name != "source")]
    for value in sections:
        assert dataclasses.is_dataclass(value)
        assert type(value).__dataclass_params__.frozen, type(value).__name__
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.experiment.duration_s = 1.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.observer.beta = 0.3  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.source = "elsewhere"  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.thesis.A = ()  # type: ignore[misc, union-attr]
    # arrays come out as (nested) tuples, so nothing inside a config can be changed either
    assert isinstance(cfg.camera.K_c, tuple) and all(isinstance(row, tuple) for row in cfg.camera.K_c)
    assert isinstance(cfg.camera_motion.linear_mps, tuple)
    assert isinstance(cfg.observer.D, tuple)


def test_default_experiment_loads():
    cfg = load_config()
    assert cfg.experiment.id == "exp2_set1"


@pytest.fixture(scope="module")
def thesis_data() -> dict[str, dict]:
    with THESIS_DATA.open("rb") as fh:
        data = tomllib.load(fh)
    return {entry["id"]: entry for entry in data["experiment"]}


@pytest.mark.parametrize("name", SETS)
def test_thesis_numbers_match_reference_data(name, thesis_data):
    assert name in thesis_data
    ref = thesis_data[name]
    th = load_config(name).thesis
    assert th is not None
    assert np.array_equal(np.array(th.A), np.array(ref["A"], dtype=float))
    assert np.array_equal(np.array(th.Y), np.array(ref["Y"], dtype=float))
    assert np.array_equal(np.array(th.rms_m), np.array(ref["rms"], dtype=float))
    K, K_ref = np.array(th.K), np.array(ref["K"], dtype=float)
    assert K.shape == K_ref.shape == (3, 2)
    if name == "exp1_set4":  # the data file flags K[2][0] of this set as doubtful
        mask = np.ones_like(K, dtype=bool)
        mask[2, 0] = False
        assert np.array_equal(K[mask], K_ref[mask])
    else:
        assert np.array_equal(K, K_ref)
    for key in ("rms_without_Kc_optimization", "rms_with_Kc_optimization"):
        if key in ref:
            assert np.array_equal(np.array(getattr(th, f"{key}_m")), np.array(ref[key], dtype=float))
    # D as printed in the thesis is the D the set uses
    assert np.array_equal(np.array(load_config(name).observer.D), np.array(ref["D"], dtype=float))


@pytest.mark.parametrize("name", SETS)
def test_nominal_velocities_inside_figure_ranges_and_bounds(name):
    cm = load_config(name).camera_motion
    bounds = load_config(name).bounds
    assert len(cm.figure_linear_range_mps) == 2 and len(cm.figure_angular_range_radps) == 2
    for nominal, amp, (lo, hi), peak_max in (
        (cm.linear_mps, cm.linear_amplitude_mps, cm.figure_linear_range_mps, bounds.camera_linear_max_mps),
        (cm.angular_radps, cm.angular_amplitude_radps, cm.figure_angular_range_radps,
         bounds.camera_angular_max_radps),
    ):
        nominal, amp = np.array(nominal), np.array(amp)
        assert lo < hi
        assert np.all(nominal - amp >= lo - 1e-12), (nominal - amp, lo)
        assert np.all(nominal + amp <= hi + 1e-12), (nominal + amp, hi)
        assert np.all(np.abs(nominal) + amp <= np.array(peak_max) + 1e-12)
    # and the profile itself, sampled over a period, stays inside the figure's axes
    lo_l, hi_l = cm.figure_linear_range_mps
    lo_a, hi_a = cm.figure_angular_range_radps
    for t in np.linspace(0.0, cm.period_s, 37):
        u = np.array(cm.twist(float(t)))
        assert np.all((u[:3] >= lo_l - 1e-12) & (u[:3] <= hi_l + 1e-12))
        assert np.all((u[3:] >= lo_a - 1e-12) & (u[3:] <= hi_a + 1e-12))


@pytest.mark.parametrize("name", CONSTANT_SETS)
def test_constant_velocity_reconstruction_rule(name):
    """vcx, vcy = -A[i][2] / 30, clipped into the figure's linear axis range (the configs' comments)."""
    cfg = load_config(name)
    assert cfg.camera_motion.is_constant
    A = np.array(cfg.thesis.A)
    lo, hi = cfg.camera_motion.figure_linear_range_mps
    for i in (0, 1):
        expected = float(np.clip(-A[i][2] / 30.0, lo, hi))
        assert abs(cfg.camera_motion.linear_mps[i] - expected) <= 0.002, (i, cfg.camera_motion.linear_mps, expected)


# -- the TOML writer used below ----------------------------------------------------------------------------
@pytest.mark.parametrize("name", SETS)
def test_toml_writer_round_trips_shipped_config(name, tmp_path):
    doc = merged_dict(name)
    text = toml_dumps(doc)
    assert tomllib.loads(text) == doc
    path = tmp_path / "full.toml"
    path.write_text(text, encoding="utf-8")
    full = load_config(path)
    ref = load_config(name)
    for f in dataclasses.fields(ExperimentConfig):
        if f.name != "source":
            assert getattr(full, f.name) == getattr(ref, f.name)


def test_toml_writer_special_values():
    doc = {"top": 1, "t": {"nan": math.nan, "inf": -math.inf, "s": 'a"\\\n\t\x00\x7fé', "weird key": [[1, 2.5], []],
                           "tab": {"x": True, "": "empty key"}}}
    back = tomllib.loads(toml_dumps(doc))
    assert math.isnan(back["t"]["nan"]) and back["t"]["inf"] == -math.inf
    del back["t"]["nan"], doc["t"]["nan"]
    assert back == doc


# -- bad input ----------------------------------------------------------------------------------------------
MINIMAL = {
    "base": "defaults.toml",
    "experiment": {"id": "t"},
    "camera_motion": {"linear_mps": [0.01, 0.05, 0.0], "angular_radps": [0.0, 0.0, -0.05]},
}


def write_child(tmp_path: Path, doc: dict | None = None, text: str | None = None, name: str = "child.toml") -> Path:
    shutil.copy(DEFAULTS, tmp_path / "defaults.toml")
    path = tmp_path / name
    path.write_text(toml_dumps(doc if doc is not None else MINIMAL) if text is None else text, encoding="utf-8")
    return path


def minimal(**sections: dict) -> dict:
    doc = {k: (dict(v) if isinstance(v, dict) else v) for k, v in MINIMAL.items()}
    for section, table in sections.items():
        doc.setdefault(section, {}).update(table)
    return doc


def test_minimal_child_loads(tmp_path):
    cfg = load_config(write_child(tmp_path))
    assert cfg.experiment.id == "t"
    assert cfg.camera.frame_rate_hz == 30.0  # inherited from defaults.toml
    assert cfg.thesis is None


BAD_CASES = [
    # (id, sections to merge into the minimal child, dotted key in the message, other words in the message)
    ("unknown key", {"experiment": {"colour": "red"}}, "experiment.colour", ["unknown key", "duration_s"]),
    ("unknown key in base-provided section", {"bounds": {"x4": [0.0, 1.0]}}, "bounds.x4", ["unknown key"]),
    ("D wrong shape", {"observer": {"D": [[1.0, 0.0]]}}, "observer.D", ["shape", "3 x 1"]),
    ("D flat", {"observer": {"D": [1.0, 0.0, 0.0]}}, "observer.D", ["shape"]),
    ("K_c ragged", {"camera": {"K_c": [[1.0, 0.0, 0.0], [0.0, 1.0], [0.0, 0.0, 1.0]]}}, "camera.K_c", ["shape"]),
    ("vec3 too short", {"camera_motion": {"linear_mps": [0.01, 0.05]}}, "camera_motion.linear_mps", ["shape"]),
    ("beta nan", {"observer": {"beta": math.nan}}, "observer.beta", ["finite"]),
    ("K_c inf", {"camera": {"K_c": [[math.inf, 0.0, 300.0], [0.0, 700.0, 300.0], [0.0, 0.0, 1.0]]}},
     "camera.K_c", ["finite"]),
    ("bounds -inf", {"bounds": {"x1": [-math.inf, 0.5]}}, "bounds.x1", ["finite"]),
    ("duration negative", {"experiment": {"duration_s": -1}}, "experiment.duration_s", ["range", "-1"]),
    ("duration zero (open interval)", {"experiment": {"duration_s": 0.0}}, "experiment.duration_s", ["range"]),
    ("frame rate too high", {"camera": {"frame_rate_hz": 1e9}}, "camera.frame_rate_hz", ["range"]),
    ("velocity over range", {"camera_motion": {"linear_mps": [0.0, 6.0, 0.0]}}, "camera_motion.linear_mps",
     ["range"]),
    ("string for number", {"camera": {"frame_rate_hz": "thirty"}}, "camera.frame_rate_hz", ["number"]),
    ("bool for number", {"experiment": {"duration_s": True}}, "experiment.duration_s", ["number"]),
    ("number for bool", {"observer": {"uub": 1}}, "observer.uub", ["true or false"]),
    ("float for int", {"camera": {"width_px": 640.5}}, "camera.width_px", ["integer"]),
    ("number for string", {"experiment": {"title": 5}}, "experiment.title", ["string"]),
    ("string in matrix", {"observer": {"D": [[1.0], ["0"], [0.0]]}}, "observer.D", ["number"]),
    ("table for number", {"observer": {"beta": {"value": 0.1}}}, "observer.beta", []),
    ("bad choice", {"observer": {"estimator": "foo"}}, "observer.estimator", ["foo", "thesis", "lmi", "riccati"]),
    ("replaced key", {"observer": {"gains": "design"}}, "observer.gains", ["no longer a key", "lmi", "thesis"]),
    ("bad hold", {"observer": {"measurement_hold": "cubic"}}, "observer.measurement_hold", ["linear", "zoh"]),
    ("bad kind", {"object_motion": {"kind": "teleport"}}, "object_motion.kind",
     ["static", "line", "camera_axis", "circle", "spiral"]),
    ("bad beta string", {"observer": {"beta": "auto"}}, "observer.beta", ["derived"]),
    ("section not a table", {}, "scene", []),  # filled in by the test
    ("thesis estimator without thesis", {"observer": {"estimator": "thesis"}}, "observer.estimator", ["[thesis]"]),
    ("bounds reversed", {"bounds": {"depth_m": [2.0, 0.3]}}, "bounds.depth_m", ["below"]),
    ("D zero", {"observer": {"D": [[0.0], [0.0], [0.0]]}}, "observer.D", []),
    ("initial depth outside bounds", {"observer": {"initial_depth_m": 5.0}}, "observer.initial_depth_m", []),
    ("peak velocity over bound", {"camera_motion": {"linear_mps": [0.01, 0.06, 0.0]}}, "camera_motion.linear_mps",
     ["Assumption 2.1"]),
    ("static object that moves", {"object_motion": {"kind": "circle", "radius_m": 0.01}}, "object_motion.kind",
     ["static"]),
]


@pytest.mark.parametrize(("case", "sections", "key", "words"), BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_value_gives_one_line_config_error(tmp_path, case, sections, key, words):
    doc = minimal(**sections)
    if case == "section not a table":
        doc["scene"] = 0.8
    path = write_child(tmp_path, doc)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    err = info.value
    text = assert_one_line(err)
    assert str(path) in text
    assert err.file == str(path)
    assert key in text, text
    assert err.key.startswith(key), err.key
    for word in words:
        assert word in text, (word, text)


def test_unknown_section(tmp_path):
    path = write_child(tmp_path, minimal(camera_extras={"gain": 1.0}))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = assert_one_line(info.value)
    assert str(path) in text and "camera_extras" in text and "unknown section" in text
    assert "observer" in text  # the allowed sections are listed


@pytest.mark.parametrize("key", ["experiment.id", "camera_motion.linear_mps", "camera_motion.angular_radps"])
def test_missing_required_key(tmp_path, key):
    doc = minimal()
    section, name = key.split(".")
    del doc[section][name]
    path = write_child(tmp_path, doc)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = assert_one_line(info.value)
    assert str(path) in text and key in text and "missing" in text


def test_missing_required_key_in_full_config(tmp_path):
    doc = merged_dict("exp1_set1")
    del doc["bounds"]["depth_m"]
    path = tmp_path / "full.toml"
    path.write_text(toml_dumps(doc), encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = assert_one_line(info.value)
    assert str(path) in text and "bounds.depth_m" in text


def test_thesis_section_missing_a_key(tmp_path):
    doc = minimal(thesis={"A": [[0.0] * 3] * 3, "K": [[0.0] * 2] * 3, "rms_m": [0.0, 0.0, 0.0]})
    path = write_child(tmp_path, doc)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = assert_one_line(info.value)
    assert str(path) in text and "thesis.Y" in text


def test_missing_base_file(tmp_path):
    doc = dict(minimal(), base="no_such_defaults.toml")
    path = write_child(tmp_path, doc)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = assert_one_line(info.value)
    assert str(path) in text and "base" in text and "no_such_defaults.toml" in text


def test_base_not_a_string(tmp_path):
    path = write_child(tmp_path, dict(minimal(), base=3))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = assert_one_line(info.value)
    assert str(path) in text and "base" in text


def test_base_cycle(tmp_path):
    path = write_child(tmp_path, dict(minimal(), base="child.toml"))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = assert_one_line(info.value)
    assert "child.toml" in text and "base" in text


def test_absolute_base_path(tmp_path):
    path = tmp_path / "abs.toml"
    path.write_text(toml_dumps(dict(minimal(), base=str(DEFAULTS))), encoding="utf-8")
    cfg = load_config(path)
    assert cfg.camera.K_c == load_config("exp1_set1").camera.K_c


def test_invalid_toml_syntax(tmp_path):
    path = write_child(tmp_path, text='base = "defaults.toml"\n[experiment\nid = "t"\n')
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = assert_one_line(info.value)
    assert str(path) in text and "TOML" in text


def test_invalid_toml_in_base(tmp_path):
    shutil.copy(DEFAULTS, tmp_path / "defaults.toml")
    broken = tmp_path / "broken_base.toml"
    broken.write_text("[camera]\nwidth_px = = 3\n", encoding="utf-8")
    path = write_child(tmp_path, dict(minimal(), base="broken_base.toml"))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = assert_one_line(info.value)
    assert str(broken.resolve()) in text and "TOML" in text


def test_not_utf8(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes('[experiment]\nid = "caf\xe9"\n'.encode("latin-1"))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(path) in assert_one_line(info.value)


def test_file_that_does_not_exist(tmp_path):
    path = tmp_path / "nowhere.toml"
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = assert_one_line(info.value)
    assert str(path) in text and "not found" in text


def test_unknown_set_name():
    with pytest.raises(ConfigError) as info:
        load_config("exp9_set9")
    assert "exp9_set9" in assert_one_line(info.value)


def test_directory_instead_of_file(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_config(tmp_path)
    assert str(tmp_path) in assert_one_line(info.value)


def _broken_base(tmp_path: Path, section: str, key: str, value: Any) -> Path:
    with DEFAULTS.open("rb") as fh:
        base = tomllib.load(fh)
    base[section][key] = value
    base_path = tmp_path / "broken_defaults.toml"
    base_path.write_text(toml_dumps(base), encoding="utf-8")
    return base_path


@pytest.mark.parametrize(("section", "key", "value"), [
    ("camera", "frame_rate_hz", -30.0),
    ("camera", "K_c", [[math.inf, 0.0, 300.0], [0.0, 700.0, 300.0], [0.0, 0.0, 1.0]]),
    ("observer", "estimator", "foo"),
    ("bounds", "depth_m", [0.3]),
    ("bounds", "depth_m", [2.0, 0.3]),  # caught by the cross-checks, not the per-key conversion
])
def test_inherited_broken_key_reported_against_base(tmp_path, section, key, value):
    base_path = _broken_base(tmp_path, section, key, value)
    child = tmp_path / "child.toml"
    child.write_text(toml_dumps(dict(minimal(), base=base_path.name)), encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(child)
    err = info.value
    text = assert_one_line(err)
    assert Path(err.file) == base_path.resolve()
    assert text.startswith(str(base_path.resolve()) + ":")
    assert f"{section}.{key}" in text
    assert str(child) not in text


def test_overridden_key_reported_against_child(tmp_path):
    child = write_child(tmp_path, minimal(camera={"frame_rate_hz": -1.0}))
    with pytest.raises(ConfigError) as info:
        load_config(child)
    assert info.value.file == str(child)
    # and a broken key in the base is shadowed (never seen) when the child overrides it
    base_path = _broken_base(tmp_path, "camera", "frame_rate_hz", -30.0)
    child.write_text(toml_dumps(dict(minimal(camera={"frame_rate_hz": 25.0}), base=base_path.name)),
                     encoding="utf-8")
    assert load_config(child).camera.frame_rate_hz == 25.0


# -- loader robustness: odd but valid TOML must still give a ConfigError ------------------------------------



def test_key_with_newline_gives_one_line_message(tmp_path):
    """A quoted TOML key may contain a newline; the message must stay on one line (ConfigError's contract)."""
    path = write_child(tmp_path, minimal(experiment={"bad\nkey": 1}))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert_one_line(info.value)


def test_section_with_newline_gives_one_line_message(tmp_path):
    path = write_child(tmp_path, minimal(**{"bad\nsection": {"a": 1}}))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert_one_line(info.value)


def test_huge_integer_gives_config_error(tmp_path):
    huge = 'id = "t"\nduration_s = 1' + "0" * 400  # valid for tomllib, which does not cap integers at 64 bits
    path = write_child(tmp_path, text=toml_dumps(minimal()).replace('id = "t"', huge))
    assert tomllib.loads(path.read_text())["experiment"]["duration_s"] == 10**400
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = assert_one_line(info.value)
    assert "experiment.duration_s" in text


@pytest.mark.parametrize("base", ["\x00defaults.toml", "a" * 300 + ".toml"], ids=["nul-byte", "name-too-long"])
def test_odd_base_name_gives_config_error(tmp_path, base):
    path = write_child(tmp_path, dict(minimal(), base=base))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = assert_one_line(info.value)
    assert str(path) in text and "base" in text


# -- fuzz: one mutated key of a full config ------------------------------------------------------------------
MERGED = {name: merged_dict(name) for name in SETS}
CHOICE_WORDS = ["static", "moving", "line", "camera_axis", "circle", "spiral", "design", "thesis", "nominal",
                "linear", "zoh", "derived", "defaults.toml", ""]

scalars = st.one_of(
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.integers(min_value=-3, max_value=3),
    st.floats(),  # includes nan, +-inf, -0.0, subnormals
    st.floats(min_value=-2.0, max_value=2.0),
    st.text(max_size=10),
    st.sampled_from(CHOICE_WORDS),
    st.booleans(),
)
near_arrays = st.one_of(  # shapes the loader expects, so that some mutations get past the shape checks
    st.lists(st.floats(min_value=-1.0, max_value=1.0), min_size=2, max_size=3),
    st.lists(st.lists(st.floats(min_value=-2.0, max_value=2.0) | st.integers(-2, 2), min_size=1, max_size=3),
             min_size=1, max_size=3),
    st.lists(st.lists(st.lists(st.floats(allow_nan=True), max_size=2), max_size=2), max_size=2),
)
toml_values = st.recursive(
    scalars | near_arrays,
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=3),
    max_leaves=12,
)


@st.composite
def mutated_configs(draw: st.DrawFn) -> tuple[str, dict, str]:
    name = draw(st.sampled_from(SETS))
    doc = {s: dict(t) for s, t in MERGED[name].items()}
    sections = sorted(doc)
    section = draw(st.sampled_from(sections))
    keys = sorted(doc[section])
    action = draw(st.sampled_from(["drop", "replace", "replace", "replace", "drop_section", "replace_section",
                                   "add"]))
    if action == "drop":
        key = draw(st.sampled_from(keys))
        del doc[section][key]
        what = f"drop {section}.{key}"
    elif action == "replace":
        key = draw(st.sampled_from(keys))
        doc[section][key] = draw(toml_values)
        what = f"{section}.{key} = {doc[section][key]!r}"
    elif action == "drop_section":
        del doc[section]
        what = f"drop [{section}]"
    elif action == "replace_section":
        doc[section] = draw(toml_values)
        what = f"[{section}] = {doc[section]!r}"
    else:
        key = draw(st.text(min_size=1, max_size=8))
        doc[section][key] = draw(toml_values)
        what = f"add {section}.{key!r}"
    return name, doc, what


@settings(max_examples=150, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(mutated_configs())
def test_fuzz_one_mutated_key_gives_config_or_config_error(case):
    name, doc, what = case
    text = toml_dumps(doc)
    tomllib.loads(text)  # the writer produced valid TOML (a failure here is a bug in this test)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{name}_fuzz.toml"
        path.write_text(text, encoding="utf-8")
        try:
            cfg = load_config(path)
        except ConfigError as err:
            assert str(path) in str(err), (what, str(err))
        else:
            assert isinstance(cfg, ExperimentConfig), what
