"""``rtp calibrate``: Kc by Eq. 2-15 from a recording (``--from-recording``, ``rt_pipeline.study.calibration_run``)
and from a CSV, run in-process through ``rt_pipeline.cli.main``.

One short lockstep run of Experiment I, set 1 (static point, moving camera) is recorded; recordings that lack
something (the robot states, a tracked frame) are written from the same run's messages with the run's
recorder, less the streams or the pixels they lack.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from rt_pipeline import cli
from rt_pipeline.experiment.config import load_config
from rt_pipeline.io.recorder import FRAME_TOPIC, Recorder, read_recording
from rt_pipeline.launch.lockstep import EPOCH_NS, run_lockstep
from rt_pipeline.study.calibration_run import calibrate_recording
from rt_pipeline.wire import keys
from rt_pipeline.wire.messages import Estimate, decode

RUN_S = 3.0  # 91 frames: enough to fit Kc to well under a pixel with the true poses
SEED = 0
FRAMES = round(RUN_S * 30) + 1
STATE_TOPICS = (keys.PUMA_STATE, keys.TWO_LINK_STATE)
TRUTH_TOPICS = (keys.PUMA_TRUTH, keys.TWO_LINK_TRUTH)
#: the fit with --points truth against camera.K_c_true, px: measured over seeds 0-3 of this 3 s run at most
#: 0.73 (f), 0.21 (alpha f), 0.034 (cx), 0.023 (cy), the 1-sigma errors being 1.1, 0.27, 0.04, 0.02; seed 0 gave
#: +0.13, +0.13, -0.014, -0.016. The tolerances keep a margin of about 3 over the worst seed.
F_TOLERANCE_PX = 2.0
C_TOLERANCE_PX = 0.1


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    cfg = load_config("exp1_set1")
    cfg = dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=RUN_S))
    folder = tmp_path_factory.mktemp("calibration")
    path = folder / "exp1_set1.mcap"
    log: list[tuple[str, bytes]] = []
    run_lockstep(cfg, seed=SEED, recording=path, log=log)
    return {"cfg": cfg, "path": path, "log": log, "folder": folder}


def rewritten(run: dict, name: str, drop: tuple[str, ...] = (),
              change: Callable[[str, bytes], bytes] = lambda key, data: data) -> Path:
    """The run's messages (not its frames, nor the ``drop`` topics) through ``change`` into a new recording,
    each logged at its sample time, with the run's config."""
    path = run["folder"] / name
    recorder = Recorder(path, run["cfg"].to_dict(), {"mode": "lockstep", "seed": SEED, "t0_ns": EPOCH_NS})
    for key, data in run["log"]:
        if key != FRAME_TOPIC and key not in drop:
            recorder.add(key, change(key, data), struct.unpack_from("<q", data, 6)[0])
    recorder.close()
    return path


def untracked(key: str, data: bytes) -> bytes:
    """An estimate as it is when the marker was not found: no pixel, the no-measurement flag."""
    if key != keys.ESTIMATE:
        return data
    e = decode(data)
    assert isinstance(e, Estimate)
    return dataclasses.replace(e, pixel=(math.nan, math.nan), flags=e.flags | Estimate.FLAG_NO_MEASUREMENT).encode()


def rtp(capsys: pytest.CaptureFixture, *argv: str | Path) -> tuple[int, str, str]:
    code = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def refused(capsys: pytest.CaptureFixture, *argv: str | Path, words: tuple[str, ...] = ()) -> str:
    """Exit status 2 and one line on stderr holding each of ``words``."""
    code, _out, err = rtp(capsys, *argv)
    assert code == 2, (code, err)
    assert "Traceback" not in err and len(err.splitlines()) == 1 and err.endswith("\n"), err
    for word in words:
        assert word in err, (word, err)
    return err


def theta(K: np.ndarray) -> np.ndarray:
    return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])


def within(K: np.ndarray, K_ref: np.ndarray) -> bool:
    d = np.abs(theta(K) - theta(K_ref))
    return bool(np.all(d[:2] < F_TOLERANCE_PX) and np.all(d[2:] < C_TOLERANCE_PX))


def rotation(q: list[float]) -> np.ndarray:
    """World <- camera rotation of a unit quaternion (w, x, y, z), written out here for the independent check."""
    w, x, y, z = np.asarray(q) / np.linalg.norm(q)
    return np.array([[w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z]])


# -- the fit -------------------------------------------------------------------------------------------------
def test_truth_points_recover_the_emulated_cameras_intrinsics(run, capsys, tmp_path):
    out_json = tmp_path / "kc.json"
    code, out, err = rtp(capsys, "calibrate", "--from-recording", run["path"], "--points", "truth",
                         "--json", out_json)
    assert code == 0, err
    report = json.loads(out_json.read_text())
    K, K_true, K_config = (np.array(report[k]) for k in ("K_c", "K_c_true", "K_c_config"))
    assert np.array_equal(K_true, run["cfg"].camera.K_c_true) and np.array_equal(K_config, run["cfg"].camera.K_c)
    assert within(K, K_true), theta(K) - theta(K_true)
    assert not within(K_config, K_true)  # the configured Kc is off by 9 to 14.5 px: there was something to recover
    assert report["n"] == report["frames"] == report["tracked"] == FRAMES and report["points"] == "truth"
    assert 0.05 < report["residual_rms_px"] < 0.5  # the tracker's error, 0.1-0.3 px
    assert f"{FRAMES} correspondences" in out and "emulator's ground truth" in out
    for line in ("pixel residual RMS", "camera.K_c (the recording's config", "fit - camera.K_c:",
                 "camera.K_c_true (the intrinsics the emulated camera", "fit - camera.K_c_true:",
                 "for the config: [camera] K_c = [["):
        assert line in out, line


def test_encoder_points_are_the_default_and_the_fit_rtp_reproduce_makes(run, capsys, tmp_path):
    out_json = tmp_path / "kc.json"
    code, out, err = rtp(capsys, "calibrate", "--from-recording", run["path"], "--json", out_json)
    assert code == 0, err
    report = json.loads(out_json.read_text())
    assert report["points"] == "encoders" and "encoders' forward kinematics" in out
    # the fit study.kc gives every run its Kc with (camera.K_c_source = reestimated)
    fit, _ = calibrate_recording(read_recording(run["path"], skip=(FRAME_TOPIC,)), points="encoders")
    assert np.allclose(report["K_c"], fit.K_c, rtol=1e-12, atol=0) and math.isclose(
        report["residual_rms_px"], fit.residual_rms_px, rel_tol=1e-9)
    # the lab's points carry the camera mount's error, which the fit absorbs (measured: f +6.9, cy +4.2 px)
    assert not within(np.array(report["K_c"]), np.array(report["K_c_true"]))


# -- the CSV -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("points", ["encoders", "truth"])
def test_written_csv_reads_back_to_the_same_kc(run, capsys, tmp_path, points):
    written, from_log, from_csv = tmp_path / "sub" / "corr.csv", tmp_path / "log.json", tmp_path / "csv.json"
    code, out, err = rtp(capsys, "calibrate", "--from-recording", run["path"], "--points", points,
                         "--write-csv", written, "--json", from_log)
    assert code == 0, err
    assert f"correspondences: {written}" in out
    code, out, err = rtp(capsys, "calibrate", written, "--json", from_csv)
    assert code == 0, err
    a, b = json.loads(from_log.read_text()), json.loads(from_csv.read_text())
    assert a["K_c"] == b["K_c"] and a["n"] == b["n"] == FRAMES  # 17 digits a number: the same fit, bit for bit
    assert a["residual_rms_px"] == b["residual_rms_px"]


def test_csv_columns_are_as_documented(run, capsys, tmp_path):
    """Read with the csv module alone: m1, m2 are X/Z, Y/Z of the target in the camera frame (checked against
    the recorded truth at the nearest 1 kHz sample), u, v the recording's tracked pixels, frame and t_s which
    frame; and the emulated camera's true intrinsics map m1, m2 onto u, v to within the tracking error."""
    written = tmp_path / "truth.csv"
    code, _out, err = rtp(capsys, "calibrate", "--from-recording", run["path"], "--points", "truth",
                          "--write-csv", written)
    assert code == 0, err
    with written.open(newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = [[float(x) for x in row] for row in reader]
    assert header == ["m1", "m2", "u", "v", "frame", "t_s"]
    rec = read_recording(run["path"], skip=(FRAME_TOPIC,))
    estimates = rec.topics[keys.ESTIMATE]
    camera, target = (rec.topics[t] for t in TRUTH_TOPICS)
    camera_t = np.array([s["sample_time_ns"] for s in camera])
    target_t = np.array([s["sample_time_ns"] for s in target])
    assert len(rows) == FRAMES
    K_true = np.array(run["cfg"].camera.K_c_true)
    projection_error = []
    for m1, m2, u, v, frame, t_s in rows:
        e = estimates[int(frame)]
        assert [u, v] == e["pixel"]
        assert math.isclose(t_s, (e["sample_time_ns"] - EPOCH_NS) / 1e9, abs_tol=1e-12)
        cam = camera[int(np.argmin(np.abs(camera_t - e["sample_time_ns"])))]
        obj = target[int(np.argmin(np.abs(target_t - e["sample_time_ns"])))]
        X, Y, Z = rotation(cam["orientation"]).T @ (np.array(obj["position"]) - np.array(cam["position"]))
        assert Z > 0 and abs(m1 - X / Z) < 1e-4 and abs(m2 - Y / Z) < 1e-4  # 0.5 ms from the exposure time
        projection_error.append(np.hypot(K_true[0, 0] * m1 + K_true[0, 2] - u, K_true[1, 1] * m2 + K_true[1, 2] - v))
    assert float(np.sqrt(np.mean(np.square(projection_error)))) < 0.5


# -- what a recording may lack -------------------------------------------------------------------------------
def test_a_recording_without_tracked_frames_says_so(run, capsys):
    path = rewritten(run, "untracked.mcap", change=untracked)
    refused(capsys, "calibrate", "--from-recording", path,
            words=(str(path), "no tracked frames", f"none of the {FRAMES} frames"))


def test_a_recording_without_robot_states_says_so(run, capsys, tmp_path):
    bare = rewritten(run, "no_states.mcap", drop=STATE_TOPICS + TRUTH_TOPICS)
    for points in ("encoders", "truth"):
        refused(capsys, "calibrate", "--from-recording", bare, "--points", points,
                words=(str(bare), "no robot states", f"points = {points}"))
    lab_only = rewritten(run, "truth_only.mcap", drop=STATE_TOPICS)  # the emulator's truth, no encoder states
    err = refused(capsys, "calibrate", "--from-recording", lab_only,
                  words=(str(lab_only), f"no robot states {STATE_TOPICS[0]} and {STATE_TOPICS[1]}"))
    assert "it has the records of points = truth" in err
    out_json = tmp_path / "kc.json"
    assert rtp(capsys, "calibrate", "--from-recording", lab_only, "--points", "truth", "--json", out_json)[0] == 0
    assert within(np.array(json.loads(out_json.read_text())["K_c"]), np.array(run["cfg"].camera.K_c_true))


def test_a_recording_without_frames_or_states_names_both(run, capsys):
    path = rewritten(run, "empty.mcap", drop=(keys.ESTIMATE, *STATE_TOPICS, *TRUTH_TOPICS))
    refused(capsys, "calibrate", "--from-recording", path, words=(str(path), "no frames", "no robot states"))


def test_a_file_that_is_no_recording_is_one_line(capsys, tmp_path):
    path = tmp_path / "points.csv"
    path.write_text("m1,m2,u,v\n0.1,0.2,300,400\n")
    refused(capsys, "calibrate", "--from-recording", path, words=(str(path), "MCAP"))
    refused(capsys, "calibrate", "--from-recording", tmp_path / "missing.mcap", words=("no such file",))


# -- the command line ----------------------------------------------------------------------------------------
def test_exactly_one_of_csv_and_from_recording(run, capsys, tmp_path):
    csv_path = tmp_path / "points.csv"
    csv_path.write_text("m1,m2,u,v\n0.1,0.2,360,550\n0.2,0.0,415,400\n0.0,0.1,304,475\n")
    refused(capsys, "calibrate", words=("CSV", "--from-recording"))
    refused(capsys, "calibrate", csv_path, "--from-recording", run["path"], words=("not both",))
    refused(capsys, "calibrate", csv_path, "--points", "truth", words=("--points goes with --from-recording",))
    refused(capsys, "calibrate", csv_path, "--write-csv", tmp_path / "out.csv",
            words=("--write-csv goes with --from-recording",))
    refused(capsys, "calibrate", "--from-recording", run["path"], "--points", "lab", words=("--points",))
    assert rtp(capsys, "calibrate", csv_path)[0] == 0  # the positional form still works


def test_help_explains_the_columns_both_forms_and_every_default(capsys):
    code, out, _err = rtp(capsys, "calibrate", "--help")
    assert code == 0
    text = " ".join(out.split())
    for words in ("m1, m2 normalised coordinates X/Z, Y/Z of the target in the camera frame, from the known geometry",
                  "u, v the pixel where the tracker found the target", "are ignored", "rtp calibrate CSV",
                  "rtp calibrate --from-recording LOG [--points encoders|truth] [--write-csv OUT.csv]"):
        assert words in text, words
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for action in sub.choices["calibrate"]._actions:
        if action.dest != "help":
            assert action.help and "default" in action.help, action.dest
