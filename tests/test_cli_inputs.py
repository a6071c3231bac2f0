"""Every kind of bad input to ``rtp`` ends with exit status 2 and one line on stderr naming what is at fault (an
option, a path, a key), never a traceback or a wait: option values, output folders and files that cannot be
written, and input files that are no CSV, config or recording of rtp (FIFOs among them). Run in-process
(``rt_pipeline.cli.main``), which returns the status."""

from __future__ import annotations

import errno
import json
import os
import random
from pathlib import Path

import pytest

from rt_pipeline import cli
from rt_pipeline.errors import UserError
from rt_pipeline.experiment.config import load_config
from rt_pipeline.io.mcap_writer import McapWriter


def rtp(capsys: pytest.CaptureFixture, *argv: str | Path) -> tuple[int, str, str]:
    code = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def assert_refused(capsys: pytest.CaptureFixture, *argv: str | Path, words: tuple[str, ...] = ()) -> str:
    code, _out, err = rtp(capsys, *argv)
    assert code == 2, (code, err)
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1 and err.endswith("\n"), err
    for word in words:
        assert word in lines[0], (word, lines[0])
    return lines[0]


def unwritable_folder() -> Path:
    """A folder in which not even root can make a file (sysfs); skip where there is none."""
    folder = Path("/sys")
    try:
        with (folder / "rtp-probe").open("w"):
            pass
    except OSError:
        return folder
    (folder / "rtp-probe").unlink()
    pytest.skip("no folder here refuses new files")


@pytest.fixture
def points_csv(tmp_path: Path) -> Path:
    rng = random.Random(0)
    rows = ["m1,m2,u,v"]
    for _ in range(30):
        m1, m2 = rng.uniform(-0.5, 0.5), rng.uniform(-0.4, 0.2)
        rows.append(f"{m1},{m2},{552.0 * m1 + 304.0 + rng.gauss(0, 0.2)},{737.5 * m2 + 331.5 + rng.gauss(0, 0.2)}")
    path = tmp_path / "points.csv"
    path.write_text("\n".join(rows) + "\n")
    return path


# -- option values -------------------------------------------------------------------------------------------
BAD_OPTIONS = [
    (["run", "--seed", "-1"], "--seed"),
    (["simulate", "--seed", "-1"], "--seed"),
    (["bench", "--seed", "-3"], "--seed"),
    (["soak", "--seed", "1.5"], "--seed"),
    (["reproduce", "--seeds", "0"], "--seeds"),
    (["compare", "--seeds", "-2"], "--seeds"),
    (["simulate", "--duration", "1e300"], "--duration"),
    (["run", "--duration", "nan"], "--duration"),
    (["reproduce", "--duration", "0"], "--duration"),
    (["design", "exp1_set1", "--beta", "1e300"], "--beta"),
    (["replay", "x.mcap", "--beta", "inf"], "--beta"),
    (["simulate", "--noise-px", "-1"], "--noise-px"),
    (["reproduce", "--estimators", ",,"], "--estimators"),
    (["reproduce", "--estimators", ""], "--estimators"),
    (["compare", "--estimators", " , "], "--estimators"),
    (["compare", "--estimators", "kalman"], "kalman"),
    (["reproduce", "--sets", ","], "--sets"),
    (["compare", "--sets", ""], "--sets"),
    (["reproduce", "--sets", "exp9_set9"], "exp9_set9"),
    ([], "command"),
    (["fly"], "fly"),
]


@pytest.mark.parametrize(("argv", "word"), BAD_OPTIONS, ids=[" ".join(a) or "nothing" for a, _ in BAD_OPTIONS])
def test_a_bad_option_value_is_one_line(capsys, tmp_path, argv, word):
    if argv[:1] in (["reproduce"], ["compare"]):
        argv = [*argv, "--out", str(tmp_path / "out")]
    assert_refused(capsys, *argv, words=(word,))
    assert not (tmp_path / "out").exists()  # refused before anything ran


def test_names_are_trimmed_and_taken_once():
    assert cli._names_of(" lmi, thesis,,lmi ", cli.ESTIMATORS, "--estimators", "estimator") == ("lmi", "thesis")
    with pytest.raises(UserError, match="--sets"):
        cli._sets(" ,")
    assert cli._sets(None) == cli.list_experiments()


# -- output folders and files --------------------------------------------------------------------------------
OUT_COMMANDS = [["run"], ["simulate"], ["bench"], ["soak"], ["reproduce"], ["compare"], ["report", "x.mcap"]]


@pytest.mark.parametrize("command", OUT_COMMANDS, ids=[c[0] for c in OUT_COMMANDS])
def test_out_naming_a_file_or_an_unwritable_folder_is_one_line(capsys, tmp_path, command):
    a_file = tmp_path / "a_file"
    a_file.write_text("x\n")
    assert_refused(capsys, *command, "--out", a_file, words=("--out", str(a_file), "not a folder"))
    assert_refused(capsys, *command, "--out", a_file / "sub", words=("--out", str(a_file / "sub")))
    folder = unwritable_folder()
    assert_refused(capsys, *command, "--out", folder / "rtp", words=("--out", str(folder / "rtp"), "cannot write"))


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_out_naming_a_read_only_folder_is_one_line(capsys, tmp_path):
    folder = tmp_path / "read_only"
    folder.mkdir(mode=0o555)
    assert_refused(capsys, "run", "--out", folder, words=("--out", str(folder), "cannot write"))


def test_json_that_cannot_be_written_is_one_line(capsys, tmp_path, points_csv):
    a_file = tmp_path / "a_file"
    a_file.write_text("x\n")
    for target, word in ((tmp_path, "folder"), (a_file / "x.json", "not a folder"),
                         (unwritable_folder() / "x.json", "cannot write")):
        assert_refused(capsys, "calibrate", points_csv, "--json", target, words=("--json", str(target), word))


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
def test_json_onto_a_full_disk_is_one_line(capsys, points_csv):
    assert_refused(capsys, "calibrate", points_csv, "--json", "/dev/full",
                   words=("/dev/full", os.strerror(errno.ENOSPC)))


def test_calibrate_writes_its_json(capsys, tmp_path, points_csv):
    target = tmp_path / "deep" / "kc.json"
    code, out, err = rtp(capsys, "calibrate", points_csv, "--json", target)
    assert code == 0, err
    assert json.loads(target.read_text())["n"] == 30 and "Kc" in out
    assert [p.name for p in target.parent.iterdir()] == ["kc.json"]  # no part file left beside it


def test_output_dir_makes_a_writable_folder_or_says_why_not(tmp_path):
    made = cli._output_dir(tmp_path / "a" / "b")
    assert made.is_dir()
    (tmp_path / "f").write_text("")
    with pytest.raises(UserError, match=r"--out .*not a folder"):
        cli._output_dir(tmp_path / "f")
    with pytest.raises(UserError, match="--plot"):
        cli._output_dir(tmp_path / "f" / "sub", "--plot")
    with pytest.raises(UserError, match="cannot write"):
        cli._output_dir(unwritable_folder())


# -- input files ---------------------------------------------------------------------------------------------
CSV_FILES = {
    "binary": random.Random(2).randbytes(4096),
    "control characters": b"\x1c\x0b\x0c" * 100 + b"\n1,2\n",
    "NUL bytes": b"m1,m2,u,v\n0.1,0.2\x00,300,400\n0.3,0.4,500,600\n",
    "field over the csv limit": b"m1,m2,u,v\n" + b"1" * 200_000 + b",1,1,1\n",
    "utf-16": "m1,m2,u,v\n0.1,0.2,300,400\n".encode("utf-16"),
    "empty": b"",
    "identical points": b"m1,m2,u,v\n" + b"0.1,0.2,300,400\n" * 10,
}


@pytest.mark.parametrize("name", list(CSV_FILES))
def test_calibrate_on_a_broken_csv_is_one_line(capsys, tmp_path, name):
    path = tmp_path / "points.csv"
    path.write_bytes(CSV_FILES[name])
    assert_refused(capsys, "calibrate", path, words=(str(path),))


@pytest.mark.timeout(20)
def test_calibrate_on_a_fifo_a_folder_or_a_device_is_one_line(capsys, tmp_path):
    fifo = tmp_path / "points.csv"
    os.mkfifo(fifo)
    assert_refused(capsys, "calibrate", fifo, words=(str(fifo), "FIFO"))
    assert_refused(capsys, "calibrate", tmp_path, words=(str(tmp_path), "folder"))
    assert_refused(capsys, "calibrate", "/dev/zero", words=("/dev/zero", "device"))
    assert_refused(capsys, "calibrate", tmp_path / "missing.csv", words=("no such file",))


@pytest.mark.timeout(20)
def test_a_config_that_is_a_fifo_or_nests_too_deeply_is_one_line(capsys, tmp_path):
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    assert_refused(capsys, "design", fifo, words=(str(fifo), "FIFO"))
    deep = tmp_path / "deep.toml"
    deep.write_text("[experiment]\ntitle = " + "[" * 100_000 + "]" * 100_000 + "\n")
    assert_refused(capsys, "design", deep, words=(str(deep), "nested"))


def _recording(path: Path, config: dict | None, run: dict[str, str] | None = None) -> Path:
    with path.open("wb") as fh:
        writer = McapWriter(fh)
        if config is not None:
            writer.add_metadata("rtp.config", {"json": json.dumps(config)})
        if run is not None:
            writer.add_metadata("rtp.run", run)
        writer.finish()
    return path


@pytest.mark.timeout(20)
@pytest.mark.parametrize("command", ["replay", "report"])
def test_replay_and_report_of_what_is_no_recording_is_one_line(capsys, tmp_path, command):
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")
    fifo = tmp_path / "fifo.mcap"
    os.mkfifo(fifo)
    foreign = _recording(tmp_path / "foreign.mcap", None)
    absurd = load_config("exp2_set1").to_dict()
    absurd["experiment"]["duration_s"] = 1e9
    absurd_path = _recording(tmp_path / "absurd.mcap", absurd)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(absurd_path.read_bytes()[:40])
    bad_run = _recording(tmp_path / "bad_run.mcap", load_config("exp2_set1").to_dict(), {"seed": "{"})
    for path, words in ((text, ("MCAP",)), (fifo, ("FIFO",)), (tmp_path, ("folder",)), ("/dev/zero", ("device",)),
                        (foreign, ("rtp.config",)), (cut, ("cut",)),
                        (absurd_path, ("experiment.duration_s", "out of range")), (bad_run, ("rtp.run", "seed"))):
        assert_refused(capsys, command, path, words=(str(path), *words))
