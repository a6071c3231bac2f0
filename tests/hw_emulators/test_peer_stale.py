"""A robot whose supervisor (the launcher) goes silent brings its arm to a controlled stop and says so; the
ramp itself is checked on the stations in process."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from hw_emulators.control.camera_motion import plan_camera_motion
from hw_emulators.control.puma_station import PumaStation, PumaStationConfig
from hw_emulators.models import puma560 as pm
from rt_pipeline.experiment.config import load_config
from rt_pipeline.io.bus import Bus, BusConfig, free_tcp_port
from rt_pipeline.rt.handshake import CONTROL_KEY
from rt_pipeline.wire.messages import (
    Health,
    ProcessState,
    RobotState,
    decode,
    robot_states_in,
    split_robot_states,
)

pytestmark = pytest.mark.realtime  # wall-clock timing: `make test` runs it alone


def _drain(sub, sink: list) -> None:
    while (sample := sub.try_recv()) is not None:
        data = sample.payload.to_bytes()
        parts = split_robot_states(data) if robot_states_in(data) else [data]  # the truth comes in batches
        sink.extend((time.monotonic_ns(), decode(part)) for part in parts)


@pytest.mark.slow
def test_the_two_link_stops_its_arm_when_the_launcher_goes_silent(tmp_path):
    cfg = load_config("exp2_set1")  # a moving target: the two-link arm is under way
    config = tmp_path / "config.json"
    config.write_text(json.dumps(cfg.to_dict()))
    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    with Bus(BusConfig(listen=(hub,))) as bus:
        control = bus.publisher(CONTROL_KEY)
        health_sub = bus.subscribe_fifo("rtp/two_link/health", 4096)
        truth_sub = bus.subscribe_fifo("rtp/two_link/truth", 1 << 16)
        proc = subprocess.Popen([sys.executable, "-m", "hw_emulators.devices.two_link", "--config", str(config),
                                 "--connect", hub], stderr=subprocess.PIPE, text=True)
        health: list = []
        truth: list = []
        try:
            deadline = time.monotonic() + 60
            while not any(isinstance(m, Health) for _, m in health) and time.monotonic() < deadline:
                _drain(health_sub, health)
                time.sleep(0.05)
            assert health, "the device never reported READY"
            t0 = time.monotonic_ns() + 2_300_000_000  # its loop starts 2 s before t0 (the ramp)
            control.put(json.dumps({"command": "start", "t0_ns": t0}).encode())
            last_beat = 0
            while time.monotonic_ns() < t0 + 1_000_000_000:  # heartbeats until 1 s into the run
                control.put(b'{"command": "heartbeat"}')
                last_beat = time.monotonic_ns()
                _drain(health_sub, health)
                _drain(truth_sub, truth)
                time.sleep(0.1)
            end = time.monotonic() + 2.5  # then silence
            while time.monotonic() < end:
                _drain(health_sub, health)
                _drain(truth_sub, truth)
                time.sleep(0.05)
            control.put(b'{"command": "stop"}')
            assert proc.wait(timeout=10) == 0
            log = proc.stderr.read()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    states = [(m.sample_time_ns, m.state) for _, m in health if isinstance(m, Health)]
    held_at = next(t for t, s in states if s == ProcessState.HELD)
    assert any(s == ProcessState.RUNNING for _, s in states)
    delay = (held_at - last_beat) / 1e9
    assert 0.5 <= delay < 0.8, delay  # peer_stale_s = 0.5, checked at the 10 Hz health ticks
    assert "controlled stop" in log
    qd = np.array([m.qd for _, m in truth if isinstance(m, RobotState)])
    t = np.array([m.sample_time_ns for _, m in truth if isinstance(m, RobotState)])
    moving = np.abs(qd[(t > held_at - 300_000_000) & (t < held_at)]).max()
    assert moving > 0.01  # rad/s: the arm was under way
    after = np.abs(qd[t > held_at + 1_200_000_000]).max()
    assert after < 0.1 * moving  # at rest (and held, up to the holding loop's jitter) once the ramp is over
    late = t > held_at - 50_000_000  # a loop that skipped periods publishes samples more than 1 ms apart
    accel = (np.abs(np.diff(qd[late], axis=0)) / (np.diff(t[late])[:, None] / 1e9)).max()
    assert accel < 5.0  # rad/s^2: a ramp, not a jolt


def test_the_puma_ramp_brings_the_arm_to_rest_at_the_set_deceleration():
    cfg = load_config("exp1_set1")
    twist, duration = cfg.camera_motion.twist, 3.0
    start = pm.tool_pose(pm.DOWNWARD_START_Q, pm.DEFAULT_TOOL)
    plan = plan_camera_motion(twist, duration, start, pm.DOWNWARD_START_Q, pm.DEFAULT_TOOL)
    station = PumaStation(PumaStationConfig(), plan)
    qd = []
    for k, t in enumerate(plan.t):
        if t > 1.5:
            break
        if abs(t - 1.0) < 1e-9 or (station.stopping_since is None and t > 1.0):
            station.begin_controlled_stop(float(t), deceleration=0.5)
        station.update(float(t))
        qd.append(station.plant.qd)
        if k > 10_000:
            break
    qd = np.array(qd)
    i_stop = int(np.searchsorted(plan.t, 1.0))
    speed_before = np.abs(qd[i_stop - 5]).max()
    assert speed_before > 0.01
    ramp_s = speed_before / 0.5
    i_rest = i_stop + int((ramp_s + 0.3) / 1e-3)
    assert np.abs(qd[i_rest:]).max() < 0.1 * speed_before  # at rest, up to the holding loop's jitter
    assert station.stopping_since == pytest.approx(1.0, abs=1e-6)
    assert max(station.controller.pid.saturations) == 0
