"""rt_pipeline.experiment.config at the edge of what it accepts: files that are no config (a FIFO, a device, a
folder, nesting no config has, an oversized file) and numbers that are finite but not sane for the machine (a
frame rate of 1e-300 Hz, an RK4 substep that never ends a frame, a 100000 px wide image). Each is a
``ConfigError`` in one line naming the file and the dotted key, raised without reading a FIFO or a device."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from rt_pipeline.errors import ConfigError
from rt_pipeline.experiment.config import (
    CONFIG_DIR,
    MAX_CONFIG_BYTES,
    MAX_SUBSTEPS_PER_FRAME,
    config_from_dict,
    load_config,
)

BASE = CONFIG_DIR / "exp2_set1.toml"


def child(tmp_path: Path, body: str, name: str = "child.toml") -> Path:
    path = tmp_path / name
    path.write_text(f'base = "{BASE}"\n\n{body}\n', encoding="utf-8")
    return path


def refused(path: Path | str, key: str = "", *words: str, file: Path | str | None = None) -> str:
    """load_config(path) raises ConfigError in one line naming the file (``file``, default ``path``) and key."""
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = str(info.value)
    assert "\n" not in text and text.isprintable(), text
    assert str(file if file is not None else path) in text, text
    assert info.value.key.startswith(key), (info.value.key, text)
    for word in words:
        assert word in text, (word, text)
    return text


# -- files that are no config ----------------------------------------------------------------------------------
@pytest.mark.timeout(20)
def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path):
    fifo = tmp_path / "config.toml"
    os.mkfifo(fifo)
    refused(fifo, "", "FIFO")


@pytest.mark.timeout(20)
def test_a_fifo_as_the_base_is_refused_against_the_child(tmp_path):
    os.mkfifo(tmp_path / "base.toml")
    path = tmp_path / "child.toml"
    path.write_text('base = "base.toml"\n')
    refused(path, "base", "FIFO")


@pytest.mark.timeout(20)
@pytest.mark.parametrize("device", ["/dev/null", "/dev/zero"])
def test_a_device_is_refused_without_reading_it(device):
    refused(device, "", "character device")


def test_a_folder_is_refused(tmp_path):
    refused(tmp_path, "", "folder")


def test_an_oversized_file_is_refused(tmp_path):
    path = child(tmp_path, "# " + "x" * MAX_CONFIG_BYTES)
    refused(path, "", "larger than")


@pytest.mark.parametrize("depth", [5, 1000, 100_000])
@pytest.mark.parametrize("kind", ["array", "inline table"])
def test_deep_nesting_is_refused(tmp_path, kind, depth):
    value = "[" * depth + "]" * depth if kind == "array" else "{a = " * depth + "1" + "}" * depth
    path = child(tmp_path, f"[experiment]\ntitle = {value}")
    text = refused(path, "", "nested")
    assert len(text) < 400, text


def test_shallow_nesting_names_the_key(tmp_path):
    refused(child(tmp_path, "[experiment]\ntitle = [[[[1]]]]"), "experiment.title", "nested")


# -- numbers that are finite but not sane ----------------------------------------------------------------------
BAD = [
    ("frame rate 1e-300", "[camera]\nframe_rate_hz = 1e-300", "camera.frame_rate_hz", ["range"]),
    ("frame rate 0.5", "[camera]\nframe_rate_hz = 0.5", "camera.frame_rate_hz", ["range"]),
    ("frame rate 1e4", "[camera]\nframe_rate_hz = 1e4", "camera.frame_rate_hz", ["range"]),
    ("substep 1e-300", "[observer]\nsubstep_s = 1e-300", "observer.substep_s", ["range"]),
    ("substep over a frame", "[observer]\nsubstep_s = 0.05", "observer.substep_s", ["frame period"]),
    ("substeps a frame", "[observer]\nsubstep_s = 1e-5", "observer.substep_s", [str(MAX_SUBSTEPS_PER_FRAME)]),
    ("width 100000", "[camera]\nwidth_px = 100000", "camera.width_px", ["range", "8192"]),
    ("width 16", "[camera]\nwidth_px = 16", "camera.width_px", ["range", "32"]),
    ("height 100000", "[camera]\nheight_px = 100000", "camera.height_px", ["range"]),
    ("height 0", "[camera]\nheight_px = 0", "camera.height_px", ["range"]),
    ("exposure over a frame", "[camera]\nexposure_s = 0.04", "camera.exposure_s", ["frame period"]),
    ("exposure at 60 Hz", "[camera]\nframe_rate_hz = 60.0\nexposure_s = 0.02", "camera.exposure_s", ["0.01667"]),
    ("exposure 1e-300", "[camera]\nexposure_s = 1e-300", "camera.exposure_s", ["range"]),
    ("settle at the end", "[experiment]\nduration_s = 3.0\nsettle_s = 3.0", "experiment.settle_s",
     ["experiment.duration_s"]),
    ("settle after the end", "[experiment]\nduration_s = 1.0\nsettle_s = 2.0", "experiment.settle_s", []),
    ("duration 1e-300", "[experiment]\nduration_s = 1e-300", "experiment.duration_s", ["range"]),
    ("duration 1e9", "[experiment]\nduration_s = 1e9", "experiment.duration_s", ["range"]),
    ("K_c zero", "[camera]\nK_c = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]", "camera.K_c",
     ["[0, 0, 1]"]),
    ("K_c_true no focal length", "[camera]\nK_c_true = [[0.0, 0.0, 300.0], [0.0, 700.0, 300.0], [0.0, 0.0, 1.0]]",
     "camera.K_c_true", ["focal"]),
    ("K_c 1e300", "[camera]\nK_c = [[1e300, 0.0, 300.0], [0.0, 700.0, 300.0], [0.0, 0.0, 1.0]]", "camera.K_c",
     ["range"]),
    ("D 1e300", "[observer]\nD = [[1e300], [0.0], [0.0]]", "observer.D", ["range"]),
    ("thesis K 1e300", "[thesis]\nK = [[1e300, 0.0], [0.0, 1.0], [0.0, 0.0]]", "thesis.K", ["range"]),
    ("depth 1e-300", "[bounds]\ndepth_m = [1e-300, 2.0]", "bounds.depth_m", ["range"]),
    ("gap under a frame", "[observer]\nmax_measurement_gap_s = 0.01", "observer.max_measurement_gap_s",
     ["frame period"]),
    ("LMI margin 1e-300", "[observer]\nlmi_margin = 1e-300", "observer.lmi_margin", ["range"]),
    ("full well 1e-300", "[camera]\nfull_well_e = 1e-300", "camera.full_well_e", ["range"]),
    ("period 1e-300", "[camera_motion]\nperiod_s = 1e-300", "camera_motion.period_s", ["range"]),
    ("window over the image", "[camera]\nwidth_px = 32\nheight_px = 32\n[tracker]\nwindow_px = 41",
     "tracker.window_px", ["32 x 32"]),
    ("KLT threshold 1e-300", "[tracker]\nfb_threshold_px = 1e-300", "tracker.fb_threshold_px", ["range"]),
    ("pixel noise 0", "[camera]\npixel_noise_px = 0.0", "camera.pixel_noise_px", ["range"]),
    ("device not a module", '[devices]\npuma = "python -c 1"', "devices.puma", ["module"]),
    ("huge integer", "[camera]\nwidth_px = 1180591620717411303424", "camera.width_px", []),
]


@pytest.mark.parametrize(("body", "key", "words"), [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_a_number_the_machine_cannot_run_is_refused(tmp_path, body, key, words):
    path = child(tmp_path, body)
    refused(path, key, key, *words)


GOOD = [
    ("fastest camera", "[camera]\nframe_rate_hz = 1000.0\nexposure_s = 0.0005\n"
                       "[observer]\nsubstep_s = 0.001\nmax_measurement_gap_s = 0.25"),
    ("slowest camera", "[camera]\nframe_rate_hz = 1.0\nexposure_s = 0.5\n[observer]\nmax_measurement_gap_s = 2.5"),
    ("smallest image", "[camera]\nwidth_px = 32\nheight_px = 32\n[tracker]\nwindow_px = 21"),
    ("largest image", "[camera]\nwidth_px = 8192\nheight_px = 8192"),
    ("most substeps", f"[observer]\nsubstep_s = {1.0 / 30.0 / MAX_SUBSTEPS_PER_FRAME!r}"),
    ("one substep a frame", f"[observer]\nsubstep_s = {1.0 / 30.0!r}"),
    ("external device", '[devices]\ncamera = "external"'),
]


@pytest.mark.parametrize("body", [c[1] for c in GOOD], ids=[c[0] for c in GOOD])
def test_the_edges_of_the_ranges_load(tmp_path, body):
    load_config(child(tmp_path, body))


def test_a_recorded_config_is_checked_like_a_file():
    data = load_config("exp2_set1").to_dict()
    config_from_dict(data, "run.mcap (rtp.config)")  # as recorded: accepted
    data["experiment"]["duration_s"] = 1e9
    with pytest.raises(ConfigError) as info:
        config_from_dict(data, "run.mcap (rtp.config)")
    assert str(info.value).startswith("run.mcap (rtp.config): experiment.duration_s: ")


def test_a_run_shortened_by_code_may_end_before_it_settles():
    """settle_s < duration_s is a file's rule: ``rtp run --duration 2`` of a set that settles at 3 s records a
    config the loader still takes back (its RMS is n/a), while a file saying so is refused."""
    data = load_config("exp2_set1").to_dict()
    data["experiment"]["duration_s"] = 2.0
    assert config_from_dict(data, "short.mcap (rtp.config)").experiment.settle_s == 3.0
