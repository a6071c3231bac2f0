"""Bad inputs at every entry point of ``rtp``, each run as a subprocess with a timeout, counted by outcome.

    .venv/bin/python benchmarks/fuzz_inputs.py [--root DIR] [--jobs 2] [--timeout 45] [--only GROUP,...]
                                               [--recording MCAP] [--json PATH] [-v]

``--root``: the source tree to test (default: this one); ``python -m rt_pipeline`` runs there with the tree first
on ``PYTHONPATH``, so an unpacked copy of another commit can be measured with the same cases. The groups:

- config: every numeric key of every section (read from the tree's loader) set to 0, -1, 1e-300, 1e300, a huge
  integer and a string, then ``rtp run CONFIG --mode lockstep`` on a 0.5 s run; deeply nested TOML; a FIFO,
  a folder, a device file, binary bytes and an empty file as the config or as its ``base``.
- cli: option values (negative seeds, no seeds, empty name lists, non-finite or huge durations and betas) and
  output paths (an existing file, a folder that cannot be written, a full device) for each command.
- csv: ``rtp calibrate`` of a valid file and of broken ones (binary, NUL bytes, a FIFO, a folder, a device,
  missing columns, non-numbers, a field over the csv module's limit, degenerate points).
- recording: ``rtp report`` and ``rtp replay`` of files that are no recording of rtp (text, a FIFO, a folder,
  a device, an MCAP without the rtp.config metadata or with a broken one), of a real recording cut at many
  byte offsets, and of one whose metadata is absurd (each rewritten with the library's writer).

Outcomes, one each: hang (no exit within the timeout; the process group is killed), traceback (stderr has
"Traceback"), exit 0, exit 2, other exit. Also counted: exit 2 whose stderr is not exactly one line, and exit 0
on an input built to be bad (each case says whether it is bad, valid, or either: 0, -1 and 1e-300 are valid
for some keys). Every child runs under an 8 GiB address-space limit, so that one reading a device file without
end fails instead of filling the machine. Exit status: 0 when no case hung, printed a traceback, left more than
one line with exit 2 or passed a bad input; 1 otherwise.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import dataclasses
import json
import os
import random
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GROUPS = ("config", "cli", "csv", "recording")
#: what each numeric key is set to
EXTREMES: tuple[tuple[str, object], ...] = (("0", 0), ("-1", -1), ("1e-300", 1e-300), ("1e300", 1e300),
                                            ("2**70", 2**70), ("string", "x"))
#: values no numeric key of a lab may take
ALWAYS_BAD = {"1e300", "2**70", "string"}
#: keys that name a positive physical quantity: 0, -1 and 1e-300 are bad too
POSITIVE_KEYS = {
    "experiment.duration_s", "camera.width_px", "camera.height_px", "camera.frame_rate_hz", "camera.exposure_s",
    "camera.full_well_e", "camera.gain_dn_per_e", "camera.K_c", "camera.K_c_true", "camera_motion.period_s",
    "object_motion.period_s", "scene.camera_height_m", "bounds.depth_m", "observer.substep_s",
    "observer.initial_depth_m", "observer.lmi_margin", "observer.velocity_stale_s", "observer.max_measurement_gap_s",
    "tracker.window_px", "tracker.fb_threshold_px", "link.baudrate", "link.max_speed_mps", "link.max_rate_radps",
    "realtime.hang_timeout_s", "realtime.peer_stale_s",
}
ADDRESS_SPACE_LIMIT = 8 << 30


@dataclasses.dataclass
class Case:
    group: str
    name: str
    argv: list[str]
    expect: str  # "bad", "valid" or "either"


@dataclasses.dataclass
class Outcome:
    case: Case
    kind: str  # hang, traceback, exit0, exit2, other
    returncode: int | None
    stderr: str
    seconds: float

    @property
    def one_line(self) -> bool:
        return len(self.stderr.splitlines()) == 1

    @property
    def failed(self) -> bool:
        return (self.kind in ("hang", "traceback") or (self.kind == "exit2" and not self.one_line)
                or (self.kind == "exit0" and self.case.expect == "bad"))


# -- running ------------------------------------------------------------------------------------------------
def run_case(case: Case, root: Path, timeout_s: float, scratch: Path) -> Outcome:
    out_dir = scratch / "out" / f"{case.group}-{case.name}".replace("/", "_")
    argv = [a.replace("{OUT}", str(out_dir)) for a in case.argv]
    env = {**os.environ, "PYTHONPATH": str(root), "PYTHONUNBUFFERED": "1"}
    started = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "rt_pipeline", *argv], cwd=root, env=env, text=True,
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        _, stderr = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        _, stderr = proc.communicate()
        kind, rc = "hang", None
    else:
        rc = proc.returncode
        kind = "traceback" if "Traceback" in stderr else "exit0" if rc == 0 else "exit2" if rc == 2 else "other"
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)  # a child left behind (the recorder's writer)
    shutil.rmtree(out_dir, ignore_errors=True)
    return Outcome(case, kind, rc, stderr, time.perf_counter() - started)


# -- cases: config --------------------------------------------------------------------------------------------
def _toml(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def _filled(shape: tuple[int, ...], value: object) -> object:
    return value if not shape else [_filled(shape[1:], value) for _ in range(abs(shape[0]))]


def numeric_keys(root: Path) -> list[tuple[str, tuple[int, ...] | None]]:
    """(dotted key, array shape or None) of every numeric field of the tree's config loader."""
    code = ("import json, typing, dataclasses\n"
            "from rt_pipeline.experiment import config as c\n"
            "out = []\n"
            "for s, cls in c.SECTIONS.items():\n"
            "    hints = typing.get_type_hints(cls)\n"
            "    for f in dataclasses.fields(cls):\n"
            "        shape = f.metadata.get('shape')\n"
            "        t = hints[f.name]\n"
            "        if shape is not None or t in (int, float) or typing.get_origin(t) is not None:\n"
            "            out.append([f'{s}.{f.name}', shape])\n"
            "print(json.dumps(out))\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=root, env={**os.environ, "PYTHONPATH": str(root)},
                          capture_output=True, text=True, check=True, timeout=60)
    return [(key, tuple(shape) if shape else None) for key, shape in json.loads(proc.stdout)]


def config_cases(root: Path, work: Path) -> list[Case]:
    folder = work / "configs"
    folder.mkdir()
    base = folder / "base.toml"
    base.write_text(f'base = {json.dumps(str(root / "configs" / "exp2_set1.toml"))}\n\n'
                    "[experiment]\nduration_s = 0.5\nsettle_s = 0.2\n")
    run = ["run", "--mode", "lockstep", "--out", "{OUT}", "--quiet"]
    cases = [Case("config", "base", ["run", str(base), *run[1:]], "valid")]
    for key, shape in numeric_keys(root):
        section, name = key.split(".")
        for label, value in EXTREMES:
            text = _toml(value if shape is None or isinstance(value, str) else _filled(shape, value))
            path = folder / f"{key}={label}.toml"
            path.write_text(f'base = "base.toml"\n\n[{section}]\n{name} = {text}\n')
            bad = label in ALWAYS_BAD or key in POSITIVE_KEYS
            cases.append(Case("config", f"{key}={label}", ["run", str(path), *run[1:]], "bad" if bad else "either"))
    for depth in (100, 1000, 100_000):
        path = folder / f"nested_array_{depth}.toml"
        path.write_text('base = "base.toml"\n\n[experiment]\ntitle = ' + "[" * depth + "]" * depth + "\n")
        cases.append(Case("config", f"nested array {depth}", ["design", str(path)], "bad"))
        path = folder / f"nested_table_{depth}.toml"
        path.write_text('base = "base.toml"\n\n[experiment]\ntitle = ' + "{a = " * depth + "1" + "}" * depth + "\n")
        cases.append(Case("config", f"nested inline table {depth}", ["design", str(path)], "bad"))
    fifo = folder / "fifo.toml"
    os.mkfifo(fifo)
    binary = folder / "binary.toml"
    binary.write_bytes(random.Random(1).randbytes(4096))
    empty = folder / "empty.toml"
    empty.write_text("")
    for label, target in (("fifo", fifo), ("folder", folder), ("/dev/null", "/dev/null"), ("/dev/zero", "/dev/zero"),
                          ("binary", binary), ("empty", empty)):
        cases.append(Case("config", f"config is {label}", ["design", str(target)], "bad"))
        child = folder / f"base_is_{label.strip('/').replace('/', '_')}.toml"
        child.write_text(f"base = {json.dumps(str(target))}\n")
        cases.append(Case("config", f"base is {label}", ["design", str(child)], "bad"))
    settle = folder / "settle_after_end.toml"
    settle.write_text('base = "base.toml"\n\n[experiment]\nduration_s = 1.0\nsettle_s = 2.0\n')
    cases.append(Case("config", "settle_s > duration_s", ["run", str(settle), *run[1:]], "bad"))
    exposure = folder / "exposure_over_period.toml"
    exposure.write_text('base = "base.toml"\n\n[camera]\nframe_rate_hz = 60.0\nexposure_s = 0.03\n')
    cases.append(Case("config", "exposure_s > frame period", ["run", str(exposure), *run[1:]], "bad"))
    substep = folder / "substep_over_period.toml"
    substep.write_text('base = "base.toml"\n\n[observer]\nsubstep_s = 0.5\n')
    cases.append(Case("config", "substep_s > frame period", ["run", str(substep), *run[1:]], "bad"))
    return cases


# -- cases: command lines -------------------------------------------------------------------------------------
def cli_cases(work: Path) -> list[Case]:
    folder = work / "cli"
    folder.mkdir()
    a_file = folder / "a_file"
    a_file.write_text("not a folder\n")
    csv = folder / "points.csv"
    _write_valid_csv(csv)
    unwritable = "/sys/rtp-fuzz"  # as root too: sysfs takes no new entries
    short = ["--duration", "0.3"]
    cases = [
        ("run --seed -1", ["run", "--mode", "lockstep", *short, "--seed", "-1", "--out", "{OUT}"], "bad"),
        ("simulate --seed -1", ["simulate", *short, "--seed", "-1"], "bad"),
        ("simulate --seed huge", ["simulate", *short, "--seed", str(10**40)], "either"),
        ("bench --seed -1", ["bench", *short, "--seed", "-1", "--out", "{OUT}"], "bad"),
        ("soak --seed -1", ["soak", *short, "--seed", "-1", "--out", "{OUT}"], "bad"),
        ("reproduce --seeds 0", ["reproduce", "--seeds", "0", "--sets", "exp1_set1", *short, "--out", "{OUT}"], "bad"),
        ("reproduce --seeds -3", ["reproduce", "--seeds", "-3", "--sets", "exp1_set1", *short, "--out", "{OUT}"],
         "bad"),
        ("compare --seeds 0", ["compare", "--seeds", "0", "--sets", "exp1_set1", *short, "--out", "{OUT}"], "bad"),
        ("reproduce --estimators ,,", ["reproduce", "--estimators", ",,", "--seeds", "1", "--sets", "exp1_set1",
                                       *short, "--out", "{OUT}"], "bad"),
        ("reproduce --estimators ''", ["reproduce", "--estimators", "", "--seeds", "1", "--sets", "exp1_set1",
                                       *short, "--out", "{OUT}"], "bad"),
        ("reproduce --sets ,", ["reproduce", "--sets", ",", "--seeds", "1", *short, "--out", "{OUT}"], "bad"),
        ("reproduce --sets unknown", ["reproduce", "--sets", "exp9_set9", *short, "--out", "{OUT}"], "bad"),
        ("compare --estimators ,", ["compare", "--estimators", ",", "--seeds", "1", "--sets", "exp1_set1", *short,
                                    "--out", "{OUT}"], "bad"),
        ("compare --sets ,,", ["compare", "--sets", ",,", "--seeds", "1", *short, "--out", "{OUT}"], "bad"),
        ("compare --estimators unknown", ["compare", "--estimators", "kalman", "--seeds", "1", *short,
                                          "--out", "{OUT}"], "bad"),
        ("run --out existing file", ["run", "--mode", "lockstep", *short, "--out", str(a_file)], "bad"),
        ("run --out under a file", ["run", "--mode", "lockstep", *short, "--out", str(a_file / "sub")], "bad"),
        ("run --out unwritable", ["run", "--mode", "lockstep", *short, "--out", unwritable], "bad"),
        ("simulate --out existing file", ["simulate", *short, "--out", str(a_file)], "bad"),
        ("simulate --out unwritable", ["simulate", *short, "--out", unwritable], "bad"),
        ("reproduce --out existing file", ["reproduce", "--seeds", "1", "--sets", "exp1_set1", *short,
                                           "--out", str(a_file)], "bad"),
        ("compare --out unwritable", ["compare", "--seeds", "1", "--sets", "exp1_set1", *short,
                                      "--out", unwritable], "bad"),
        ("bench --out existing file", ["bench", *short, "--out", str(a_file)], "bad"),
        ("soak --out existing file", ["soak", *short, "--out", str(a_file)], "bad"),
        ("design --json folder", ["design", "exp1_set1", "--json", str(folder)], "bad"),
        ("design --json unwritable", ["design", "exp1_set1", "--json", f"{unwritable}/d.json"], "bad"),
        ("design --json under a file", ["design", "exp1_set1", "--json", str(a_file / "d.json")], "bad"),
        ("design --json /dev/full", ["design", "exp1_set1", "--json", "/dev/full"], "bad"),
        ("calibrate --json unwritable", ["calibrate", str(csv), "--json", f"{unwritable}/c.json"], "bad"),
        ("calibrate --json /dev/full", ["calibrate", str(csv), "--json", "/dev/full"], "bad"),
        ("simulate --json unwritable", ["simulate", *short, "--json", f"{unwritable}/s.json"], "bad"),
        ("calibrate valid", ["calibrate", str(csv), "--json", str(folder / "ok.json")], "valid"),
        ("design valid", ["design", "exp1_set1"], "valid"),
        ("no command", [], "bad"),
        ("unknown command", ["fly"], "bad"),
        ("run --seed 1.5", ["run", "--seed", "1.5"], "bad"),
    ]
    for value in ("nan", "inf", "-1", "0", "1e300", "x"):
        cases.append((f"simulate --duration {value}", ["simulate", "--duration", value], "bad"))
        cases.append((f"run --duration {value}", ["run", "--mode", "lockstep", "--duration", value, "--out", "{OUT}"],
                      "bad"))
    cases.append(("reproduce --duration 1e300", ["reproduce", "--seeds", "1", "--sets", "exp1_set1", "--duration",
                                                 "1e300", "--out", "{OUT}"], "bad"))
    cases.append(("simulate --duration 1e-300", ["simulate", "--duration", "1e-300"], "either"))
    for value in ("nan", "inf", "-1", "0", "1e300"):
        cases.append((f"design --beta {value}", ["design", "exp1_set1", "--beta", value], "bad"))
    cases.append(("design --beta 1e-300", ["design", "exp1_set1", "--beta", "1e-300"], "either"))
    for value in ("nan", "-1", "1e300"):
        cases.append((f"simulate --noise-px {value}", ["simulate", *short, "--noise-px", value], "bad"))
    return [Case("cli", name, argv, expect) for name, argv, expect in cases]


# -- cases: calibration CSVs ----------------------------------------------------------------------------------
def _write_valid_csv(path: Path, n: int = 40) -> None:
    rng = random.Random(0)
    rows = ["m1,m2,u,v,frame"]
    for k in range(n):
        m1, m2 = rng.uniform(-0.5, 0.5), rng.uniform(-0.4, 0.2)
        u, v = 552.0 * m1 + 304.0 + rng.gauss(0, 0.2), 737.5 * m2 + 331.5 + rng.gauss(0, 0.2)
        rows.append(f"{m1!r},{m2!r},{u!r},{v!r},{k}")
    path.write_text("\n".join(rows) + "\n")


def csv_cases(work: Path) -> list[Case]:
    folder = work / "csv"
    folder.mkdir()
    files: dict[str, tuple[bytes, str]] = {
        "valid": (b"", "valid"),
        "empty": (b"", "bad"),
        "header only": (b"m1,m2,u,v\n", "bad"),
        "missing column": (b"m1,m2,u\n0,0,1\n1,1,2\n", "bad"),
        "not numbers": (b"m1,m2,u,v\na,b,c,d\ne,f,g,h\n", "bad"),
        "nan": (b"m1,m2,u,v\nnan,0,1,2\n0.1,0.2,3,4\n", "bad"),
        "inf": (b"m1,m2,u,v\ninf,0,1,2\n0.1,0.2,3,4\n", "bad"),
        "1e308": (b"m1,m2,u,v\n1e308,1e308,1e308,1e308\n-1e308,1e308,-1e308,1e308\n1e308,-1e308,1,1\n", "bad"),
        "short rows": (b"m1,m2,u,v\n0.1,0.2\n0.3\n", "bad"),
        "identical points": (b"m1,m2,u,v\n" + b"0.1,0.2,300,400\n" * 10, "bad"),
        "collinear points": (b"m1,m2,u,v\n" + b"".join(f"{k / 10},0,{k},0\n".encode() for k in range(10)), "bad"),
        "NUL bytes": (b"m1,m2,u,v\n0.1,0.2\x00,300,400\n0.3,0.4,500,600\n", "bad"),
        "NUL in header": (b"m1\x00,m2,u,v\n", "bad"),
        "binary": (random.Random(2).randbytes(4096), "bad"),
        "field over the csv limit": (b"m1,m2,u,v\n" + b"1" * 200_000 + b",1,1,1\n", "bad"),
        "utf-16": ("m1,m2,u,v\n0.1,0.2,300,400\n0.3,0.4,500,600\n".encode("utf-16"), "bad"),
        "control characters": (b"\x1c\x0b\x0c" * 100 + b"\n1,2\n", "bad"),
        "latin-1": ("m1,m2,u,v\n0.1,0.2,300,400\n0.3,0.4,500,600\n# caf\u00e9\n".encode("latin-1"), "bad"),
    }
    cases = []
    for name, (data, expect) in files.items():
        path = folder / (name.replace(" ", "_") + ".csv")
        if name == "valid":
            _write_valid_csv(path)
        else:
            path.write_bytes(data)
        cases.append(Case("csv", name, ["calibrate", str(path)], expect))
    fifo = folder / "fifo.csv"
    os.mkfifo(fifo)
    for name, target in (("fifo", fifo), ("folder", folder), ("/dev/null", "/dev/null"), ("/dev/zero", "/dev/zero"),
                         ("missing", folder / "missing.csv")):
        cases.append(Case("csv", name, ["calibrate", str(target)], "bad"))
    return cases


# -- cases: recordings ----------------------------------------------------------------------------------------
def _rewrite(source: Path, target: Path, edit) -> None:
    """Copy a recording with the library's writer; ``edit(name, values)`` returns a metadata record's values
    (None: left out)."""
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import Writer

    with source.open("rb") as fh, target.open("wb") as out:
        writer = Writer(out)
        writer.start(profile="", library="fuzz_inputs")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for record in StreamReader(fh).records:
            if isinstance(record, Schema) and record.id not in schemas:
                schemas[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel) and record.id not in channels:
                channels[record.id] = writer.register_channel(record.topic, record.message_encoding,
                                                              schemas.get(record.schema_id, 0), record.metadata)
            elif isinstance(record, Message):
                writer.add_message(channels[record.channel_id], record.log_time, record.data, record.publish_time,
                                   record.sequence)
            elif isinstance(record, Metadata):
                values = edit(record.name, dict(record.metadata))
                if values is not None:
                    writer.add_metadata(record.name, values)
        writer.finish()


def _config_edit(section: str, key: str, value: object):
    def edit(name: str, values: dict) -> dict:
        if name == "rtp.config":
            cfg = json.loads(values["json"])
            cfg[section][key] = value
            values = {"json": json.dumps(cfg)}
        return values
    return edit


def make_recording(root: Path, work: Path) -> Path | None:
    out = work / "recording"
    proc = subprocess.run([sys.executable, "-m", "rt_pipeline", "run", "--mode", "lockstep", "--duration", "0.5",
                           "--out", str(out), "--quiet"], cwd=root, env={**os.environ, "PYTHONPATH": str(root)},
                          capture_output=True, text=True, timeout=300, check=False)
    found = sorted(out.glob("*.mcap"))
    if not found:
        print(f"no recording could be made ({proc.returncode}): {proc.stderr.strip()[-300:]}", file=sys.stderr)
        return None
    return found[0]


def recording_cases(root: Path, work: Path, recording: Path | None) -> list[Case]:
    folder = work / "recordings"
    folder.mkdir()
    report = ["report"]

    def both(name: str, path: Path | str, expect: str) -> list[Case]:
        return [Case("recording", f"report {name}", [*report, str(path), "--out", "{OUT}"], expect),
                Case("recording", f"replay {name}", ["replay", str(path)], expect)]

    cases = []
    text = folder / "text.mcap"
    text.write_text("this is not a recording\n")
    empty = folder / "empty.mcap"
    empty.write_bytes(b"")
    binary = folder / "binary.mcap"
    binary.write_bytes(random.Random(3).randbytes(8192))
    magic = folder / "magic_only.mcap"
    magic.write_bytes(b"\x89MCAP0\r\n")
    fifo = folder / "fifo.mcap"
    os.mkfifo(fifo)
    for name, path in (("text", text), ("empty", empty), ("binary", binary), ("magic only", magic), ("fifo", fifo),
                       ("folder", folder), ("/dev/null", "/dev/null"), ("/dev/zero", "/dev/zero"),
                       ("missing", folder / "missing.mcap")):
        cases += both(name, path, "bad")
    if recording is None:
        return cases
    cases += both("whole", recording, "valid")
    rewritten = {
        "no rtp.config": lambda name, values: None if name == "rtp.config" else values,
        "rtp.config not JSON": lambda name, values: {"json": "{"} if name == "rtp.config" else values,
        "rtp.config a list": lambda name, values: {"json": "[]"} if name == "rtp.config" else values,
        "rtp.config without json": lambda name, values: {} if name == "rtp.config" else values,
        "rtp.config without sections": lambda name, values: {"json": "{}"} if name == "rtp.config" else values,
        "duration_s 1e9": _config_edit("experiment", "duration_s", 1e9),
        "width_px 100000": _config_edit("camera", "width_px", 100_000),
        "substep_s 1e-300": _config_edit("observer", "substep_s", 1e-300),
        "frame_rate_hz 1e-300": _config_edit("camera", "frame_rate_hz", 1e-300),
        "K_c a string": _config_edit("camera", "K_c_true", "x"),
        "rtp.run not JSON": lambda name, values: {"seed": "{"} if name == "rtp.run" else values,
    }
    for name, edit in rewritten.items():
        target = folder / (name.replace(" ", "_").replace(".", "_") + ".mcap")
        _rewrite(recording, target, edit)
        cases += both(name, target, "bad")
    size = recording.stat().st_size
    offsets = sorted({0, 1, 7, 8, 9, 16, 40, 100, 300, 1000, 4096, 20_000, 100_000, *(
        int(size * f) for f in (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99)),
        size - 10_000, size - 1000, size - 100, size - 30, size - 8, size - 1})
    data = recording.read_bytes()
    for k, offset in enumerate(o for o in offsets if 0 <= o < size):
        target = folder / f"cut_{offset}.mcap"
        target.write_bytes(data[:offset])
        cases.append(Case("recording", f"report cut at {offset}", [*report, str(target), "--out", "{OUT}"], "either"))
        if k % 3 == 0:
            cases.append(Case("recording", f"replay cut at {offset}", ["replay", str(target)], "either"))
    return cases


# -- main ---------------------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, default=ROOT, help="source tree to test (default: this one)")
    parser.add_argument("--jobs", type=int, default=2, help="cases run at once (default 2)")
    parser.add_argument("--timeout", type=float, default=45.0, help="seconds before a case counts as hung")
    parser.add_argument("--only", default=",".join(GROUPS), help=f"comma-separated groups ({', '.join(GROUPS)})")
    parser.add_argument("--recording", type=Path, default=None, help="the recording to cut (default: made here)")
    parser.add_argument("--json", type=Path, default=None, help="write every case's outcome as JSON")
    parser.add_argument("-v", "--verbose", action="store_true", help="list each failing case with its stderr")
    parser.add_argument("--list", action="store_true", help="print the cases and run none")
    args = parser.parse_args(argv)
    groups = [g for g in args.only.split(",") if g]
    unknown = sorted(set(groups) - set(GROUPS))
    if unknown or not groups or args.jobs < 1 or not args.timeout > 0:
        parser.error(f"--only takes {', '.join(GROUPS)}; --jobs >= 1; --timeout > 0")
    root = args.root.resolve()
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE_LIMIT, ADDRESS_SPACE_LIMIT))  # the children inherit it
    with tempfile.TemporaryDirectory(prefix="rtp-fuzz-") as tmp:
        work = Path(tmp)
        cases: list[Case] = []
        if "config" in groups:
            cases += config_cases(root, work)
        if "cli" in groups:
            cases += cli_cases(work)
        if "csv" in groups:
            cases += csv_cases(work)
        if "recording" in groups:
            recording = args.recording.resolve() if args.recording else make_recording(root, work)
            cases += recording_cases(root, work, recording)
        if args.list:
            for c in cases:
                print(f"{c.group:10s} {c.expect:7s} {c.name}")
            print(f"{len(cases)} cases")
            return 0
        print(f"{len(cases)} cases in {root} ({args.jobs} at once, {args.timeout:g} s timeout)", flush=True)
        started = time.perf_counter()
        with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
            outcomes = list(pool.map(lambda c: run_case(c, root, args.timeout, work), cases))
        elapsed = time.perf_counter() - started
    kinds = ("exit0", "exit2", "other", "traceback", "hang")
    print(f"{'group':10s}" + "".join(f"{k:>10s}" for k in (*kinds, "2+lines", "0 on bad", "total")))
    for group in [*groups, "all"]:
        mine = [o for o in outcomes if group in ("all", o.case.group)]
        count = Counter(o.kind for o in mine)
        multi = sum(o.kind == "exit2" and not o.one_line for o in mine)
        passed_bad = sum(o.kind == "exit0" and o.case.expect == "bad" for o in mine)
        print(f"{group:10s}" + "".join(f"{count[k]:10d}" for k in kinds)
              + f"{multi:10d}{passed_bad:10d}{len(mine):10d}")
    failed = [o for o in outcomes if o.failed]
    print(f"{len(failed)} of {len(outcomes)} cases failed (hang, traceback, exit 2 without one line, exit 0 on a bad "
          f"input) in {elapsed:.0f} s")
    if args.verbose:
        for o in failed + [o for o in outcomes if o.kind == "other"]:
            last = o.stderr.strip().splitlines()[-1:] or [""]
            print(f"  {o.kind:9s} {o.case.group}: {o.case.name} (rc {o.returncode}): {last[0][:200]}")
    if args.json:
        args.json.write_text(json.dumps([{"group": o.case.group, "name": o.case.name, "expect": o.case.expect,
                                          "kind": o.kind, "returncode": o.returncode, "one_line": o.one_line,
                                          "seconds": round(o.seconds, 2), "stderr": o.stderr[-2000:]}
                                         for o in outcomes], indent=1) + "\n")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
