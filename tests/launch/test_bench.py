"""`rtp bench --duration 5` runs the real-time pipeline with its baselines and writes a complete JSON (the goals
are measured, not asserted: they belong to the benchmark, not to a test on a shared machine)."""

from __future__ import annotations

import json
import math

import pytest

from rt_pipeline.cli import main
from rt_pipeline.launch.bench import percentiles

pytestmark = pytest.mark.realtime  # wall-clock timing: `make test` runs it alone

KEYS = ("n", "p50", "p90", "p99", "p999", "max")


def test_percentiles_of_raw_samples():
    s = percentiles(list(range(1, 1001)))
    assert s["n"] == 1000 and s["max"] == 1000 and abs(s["p50"] - 500.5) < 1e-9 and abs(s["p999"] - 999.001) < 1e-6
    empty = percentiles([float("nan")])
    assert empty["n"] == 0 and math.isnan(empty["p50"])


@pytest.mark.slow
def test_rtp_bench_writes_every_stage_baseline_ratio_and_loop(tmp_path):
    out = tmp_path / "bench.json"
    png = tmp_path / "bench.png"
    code = main(["bench", "exp1_set4", "--duration", "5", "--out", str(tmp_path), "--json", str(out),
                 "--plot", str(png), "--quiet", "--accept-degraded"])  # a loaded CI host may miss periods
    assert code == 0
    report = json.loads(out.read_text())
    assert report["verdict"] in ("ok", "degraded") and isinstance(report["reasons"], list)
    stages = report["stages"]
    for name in ("end_to_end", "frame", "track", "publish", "serial_velocity", "serial_velocity_paced",
                 "zenoh_velocity", "zenoh_state", "zenoh_frame", "loop_lateness_puma", "loop_lateness_two_link",
                 "loop_compute_puma", "loop_compute_two_link", "track_compute", "observer_step", "render",
                 "lmi_design"):
        assert set(KEYS) <= set(stages[name]), name
        assert stages[name]["n"] > 0, name
        assert 0 < stages[name]["p50"] <= stages[name]["p99"] <= stages[name]["max"], name
    assert stages["end_to_end"]["n"] >= 100  # 5 s at 30 Hz, nothing lost on the way
    assert stages["loop_lateness_puma"]["n"] > 4000  # 1 kHz over the run and its pre-roll
    for name in ("zenoh_velocity", "zenoh_state", "zenoh_frame", "pty"):
        assert report["baselines"][name]["n"] > 50, name
    for kind in ("velocity", "state", "frame"):  # the secured side bus, beside the open one
        assert stages[f"zenoh_secured_{kind}"]["n"] > 50, kind
        assert report["ratios"][f"zenoh_secured_{kind}"] == pytest.approx(
            stages[f"zenoh_secured_{kind}"]["p50"] / report["baselines"][f"zenoh_{kind}"]["p50"])
    sec = report["security"]
    assert sec["run"] == "run"  # the default: the pipeline itself ran on the secured bus
    assert sec["added_end_to_end_p50_us"] == pytest.approx(sum(sec["added_p50_us"].values()))
    assert sec["fraction_of_end_to_end"] == pytest.approx(sec["added_end_to_end_p50_us"]
                                                          / stages["end_to_end"]["p50"])
    for name in ("zenoh_velocity", "zenoh_state", "zenoh_frame", "serial_velocity"):
        ratio = report["ratios"][name]
        assert ratio == pytest.approx(stages[name]["p50"] / report["baselines"][
            "pty" if name == "serial_velocity" else name]["p50"])
    for device in ("puma", "two_link"):
        assert report["loops"][device]["ticks"] > 4000 and report["loops"][device]["missed"] >= 0
        assert report["ratios"][f"loop_lateness_{device}"] == pytest.approx(
            stages[f"loop_lateness_{device}"]["p99"] / report["baselines"]["loop"]["p99"])
    assert report["baselines"]["loop"]["n"] > 4000  # the bare loop probe ran beside the pipeline
    assert report["ratios"]["serial_velocity_p99"] == pytest.approx(
        stages["serial_velocity"]["p99"] / report["baselines"]["pty"]["p99"])
    compute = stages["render"]["p50"] + stages["track_compute"]["p50"] + stages["observer_step"]["p50"]
    assert report["baselines"]["end_to_end"]["p50"] == pytest.approx(compute)
    assert report["ratios"]["end_to_end"] == pytest.approx(stages["end_to_end"]["p50"] / compute)
    cpu = report["cpu"]
    assert set(cpu["per_process"]) == {"puma", "two_link", "camera", "workstation", "recorder", "launcher"}
    assert all(0 < v < 2.0 for v in cpu["per_process"].values())  # two cores: no process uses more
    assert cpu["total"] == pytest.approx(sum(cpu["per_process"].values()), abs=1e-3)
    assert 4.5 < cpu["seconds"] < 8.0
    fidelity = report["fidelity"]  # the same config and seed in lockstep, beside the real-time run
    assert fidelity["seed"] == 0 and set(fidelity["rms"]) == set("xyz")
    assert fidelity["velocity_rms"]["lockstep_mps"] > 0 and fidelity["velocity_rms"]["ratio"] == pytest.approx(
        fidelity["velocity_rms"]["realtime_mps"] / fidelity["velocity_rms"]["lockstep_mps"])
    assert report["goals"] and all({"measured", "goal", "met"} <= set(g) for g in report["goals"].values())
    assert png.stat().st_size > 10_000
