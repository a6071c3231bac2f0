"""Configs drawn across the ranges the loader accepts, each run end to end in lockstep by ``rtp run``: every one
ends with a verdict (exit 0, 3 degraded or 1 failed) or is refused at load time (exit 2), never an exception.
Seeded (hypothesis, derandomised), so a failure reproduces."""

from __future__ import annotations

from pathlib import Path

from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from rt_pipeline import cli
from rt_pipeline.experiment.config import CONFIG_DIR, ESTIMATORS

# the drawn values stay inside each key's accepted range (rt_pipeline.experiment.config), wide enough to leave
# the marker out of view, let the camera pass through the table or give no parallax at all
geometry = st.fixed_dictionaries({
    "height_in_bounds": st.floats(-0.2, 1.2),  # where the camera starts in bounds.depth_m (outside: refused)
    "target_x": st.floats(-0.6, 0.6), "target_y": st.floats(-0.5, 0.5),
    "depth_lo": st.floats(0.05, 1.0), "depth_span": st.floats(0.05, 4.0),
})
motion = st.fixed_dictionaries({
    "linear": st.tuples(*[st.floats(-0.3, 0.3)] * 3),
    "angular": st.tuples(*[st.floats(-0.4, 0.4)] * 3),
    "linear_amplitude": st.tuples(*[st.floats(0.0, 0.05)] * 3),
    "period_s": st.floats(0.5, 20.0),
})
run = st.fixed_dictionaries({
    "duration_s": st.floats(0.2, 2.0),
    "estimator": st.sampled_from(ESTIMATORS),
    "object": st.sampled_from(["static", "camera_axis", "line"]),
    "object_amplitude_m": st.floats(0.0, 0.1),
})


def _toml(g: dict, m: dict, r: dict) -> str:
    lo = g["depth_lo"]
    hi = lo + g["depth_span"]
    height = max(0.05, lo + g["height_in_bounds"] * (hi - lo))
    initial = min(max(1.4, lo), hi)
    moving = r["object"] != "static"
    amplitude = r["object_amplitude_m"] if moving else 0.0
    vec = lambda v: "[" + ", ".join(f"{x:.6g}" for x in v) + "]"  # noqa: E731
    return f"""base = "{CONFIG_DIR / 'exp2_set1.toml'}"
[experiment]
id = "sweep"
object = "{'moving' if moving else 'static'}"
duration_s = {r['duration_s']:.6g}
settle_s = {r['duration_s'] / 2:.6g}
[scene]
camera_height_m = {height:.6g}
target_start_in_camera_m = [{g['target_x']:.6g}, {g['target_y']:.6g}]
[bounds]
depth_m = [{lo:.6g}, {hi:.6g}]
camera_linear_max_mps = [1.0, 1.0, 1.0]
camera_angular_max_radps = [1.0, 1.0, 1.0]
object_speed_max_mps = 1.0
[camera_motion]
linear_mps = {vec(m['linear'])}
angular_radps = {vec(m['angular'])}
linear_amplitude_mps = {vec(m['linear_amplitude'])}
period_s = {m['period_s']:.6g}
figure_linear_range_mps = []
figure_angular_range_radps = []
[object_motion]
kind = "{r['object'] if moving else 'static'}"
direction = [1.0, 0.0]
amplitude_m = {amplitude:.6g}
period_s = 4.0
[observer]
estimator = "{r['estimator']}"
initial_depth_m = {initial:.6g}
"""


@settings(max_examples=8, deadline=None, derandomize=True, database=None, phases=(Phase.generate,),
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(g=geometry, m=motion, r=run)
def test_every_accepted_config_ends_with_a_verdict_or_a_load_time_error(tmp_path: Path, g: dict, m: dict,
                                                                        r: dict) -> None:
    config = tmp_path / "sweep.toml"
    config.write_text(_toml(g, m, r))
    code = cli.main(["run", str(config), "--mode", "lockstep", "--out", str(tmp_path / "out"), "--quiet"])
    assert code in (0, 1, 2, 3), config.read_text()
