"""The PUMA workstation loop on every thesis camera profile: planned, tracked by the PID on the real plant,
measured through quantised encoders; the twist it sends follows the requested one."""

from __future__ import annotations

import numpy as np
import pytest

from hw_emulators.control.camera_motion import camera_path, centred_start, plan_camera_motion, solve_pose
from hw_emulators.control.puma_station import PumaStation, PumaStationConfig
from hw_emulators.models import puma560 as pm
from rt_pipeline.experiment.config import list_experiments, load_config

START = pm.tool_pose(np.array(pm.DOWNWARD_START_Q), pm.DEFAULT_TOOL)


def run_station(name: str):
    cfg = load_config(name)
    twist, duration = cfg.camera_motion.twist, cfg.experiment.duration_s
    T0 = centred_start(twist, duration, START[:3, :3], START[:3, 3])
    plan = plan_camera_motion(twist, duration, T0, pm.DOWNWARD_START_Q, pm.DEFAULT_TOOL)
    station = PumaStation(PumaStationConfig(), plan)
    sent, requested, t_window = [], [], []
    for k, t in enumerate(plan.t):
        station.update(float(t))
        if 0.0 <= t <= duration and k % 33 == 0:  # every 33 ms, as the 30 Hz serial sender samples
            v, w = station.sent_twist()
            sent.append((*v, *w))
            requested.append(twist(float(t) + station.config.dt))
            t_window.append(t)
    return cfg, plan, station, np.array(sent), np.array(requested)


@pytest.mark.parametrize("name", list_experiments())
def test_measured_camera_twist_follows_the_profile_and_tracking_stays_bounded(name: str) -> None:
    _, plan, station, sent, requested = run_station(name)
    assert plan.damped_steps == 0 and plan.min_manipulability > 0.05  # the path stays clear of singularities
    rms = np.sqrt(np.mean((sent - requested) ** 2, axis=0))
    assert np.all(rms[:3] < 3e-3), rms  # m/s: a few mm/s from encoder quantisation through differencing
    assert np.all(rms[3:] < 8e-3), rms  # rad/s
    assert station.tracking_error_max < 1e-3  # rad: bounded, well below a milliradian
    assert station.tracking_error_rms < 1e-4
    assert max(station.controller.pid.saturations) == 0


def test_the_plan_realises_the_profile_exactly_inside_the_window() -> None:
    cfg = load_config("exp1_set3")  # time-varying profile
    twist, duration = cfg.camera_motion.twist, cfg.experiment.duration_s
    plan = plan_camera_motion(twist, duration, START, pm.DOWNWARD_START_Q, pm.DEFAULT_TOOL)
    i0, i1 = plan.index_at(0.0), plan.index_at(duration)
    requested = np.array([twist(float(t)) for t in plan.t[i0:i1 + 1]])
    np.testing.assert_allclose(plan.twist_commanded[i0:i1 + 1], requested, atol=1e-12)
    # jerk-limited pre- and post-roll: at rest at both ends, continuous velocity at the joins
    np.testing.assert_allclose(plan.qd[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(plan.qd[-1], 0.0, atol=1e-9)
    assert np.max(np.abs(plan.qd[i0 - 1] - plan.qd[i0])) < 1e-4
    assert plan.pre_roll_s > 0.2 and plan.post_roll_s > 0.1
    # the camera starts where it was asked to, looking straight down
    np.testing.assert_allclose(pm.tool_pose(plan.q[i0], pm.DEFAULT_TOOL), START, atol=1e-9)


def test_camera_path_matches_the_planned_joint_motion() -> None:
    cfg = load_config("exp2_set1")
    twist, duration = cfg.camera_motion.twist, cfg.experiment.duration_s
    T0 = centred_start(twist, duration, START[:3, :3], START[:3, 3])
    plan = plan_camera_motion(twist, duration, T0, pm.DOWNWARD_START_Q, pm.DEFAULT_TOOL)
    assert plan.damped_steps == 0
    path = camera_path(twist, duration, T0[:3, :3], dt=0.001)
    for t in (1.0, 4.5, duration):
        i = int(round(t / 0.001))
        pose = pm.tool_pose(plan.q[plan.index_at(t)], pm.DEFAULT_TOOL)[:3, 3]
        np.testing.assert_allclose(T0[:3, 3] + path[i], pose, atol=1e-6)
    assert plan.t[plan.index_at(duration)] == pytest.approx(duration)


def test_an_unreachable_start_pose_is_a_clear_error() -> None:
    far = START.copy()
    far[:3, 3] = (3.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="within reach"):
        solve_pose(far, pm.DOWNWARD_START_Q, pm.DEFAULT_TOOL, max_iter=50)


def test_after_missed_periods_the_plant_catches_up_with_the_torque_held() -> None:
    cfg = load_config("exp1_set1")
    plan = plan_camera_motion(cfg.camera_motion.twist, 2.0, START, pm.DOWNWARD_START_Q, pm.DEFAULT_TOOL)
    steady, stalled = PumaStation(PumaStationConfig(), plan), PumaStation(PumaStationConfig(), plan)
    for k, t in enumerate(plan.t):
        if t > 1.5:
            break
        steady.update(float(t))
        if not 1200 <= k < 1210:  # ten control periods missed
            stalled.update(float(t))
    assert stalled.held_steps == 10
    assert stalled.plant.ticks == steady.plant.ticks  # the plant kept real time
    assert stalled.tracking_error_max < 2e-3  # ten held-torque steps: a small disturbance, not a jump


def test_a_loop_that_misses_periods_still_sends_the_true_camera_velocity() -> None:
    """A loaded host makes the emulator miss ticks; the lab's QNX PC did not. The twist sent over serial must
    not grow with the missed periods (differencing over the nominal dt would make it 1.5x here)."""
    cfg = load_config("exp1_set1")
    plan = plan_camera_motion(cfg.camera_motion.twist, 2.0, START, pm.DOWNWARD_START_Q, pm.DEFAULT_TOOL)
    steady, late = PumaStation(PumaStationConfig(), plan), PumaStation(PumaStationConfig(), plan)
    sent_steady, sent_late = [], []
    for k, t in enumerate(plan.t):
        steady.update(float(t))
        if k % 3 != 1 or k % 33 == 0:  # a third of the periods missed
            late.update(float(t))
        if 0.5 <= t <= 2.0 and k % 33 == 0:
            sent_steady.append(np.concatenate(steady.sent_twist()))
            sent_late.append(np.concatenate(late.sent_twist()))
    a, b = np.array(sent_steady), np.array(sent_late)
    assert late.held_steps > 400
    scale = float(np.sum(a * b) / np.sum(a * a))  # least-squares gain of the late loop's twist on the steady one
    assert scale == pytest.approx(1.0, abs=0.03), scale


@pytest.mark.parametrize("gravity_feedforward", [True, False])
def test_fused_tick_is_the_parts_stepped_one_by_one(gravity_feedforward: bool) -> None:
    """Bit for bit over 2.5 s: encoders, both velocity estimates, the PID (a start error large enough to clip a
    wrist joint and hold its integrator), the plant, missed periods (the torque held, the velocities differenced
    over the periods that passed) and the two published poses."""
    from dataclasses import replace

    from hw_emulators.control.pid import Puma560JointController
    from hw_emulators.models.encoder import BackwardDifferenceVelocity, JointEncoders

    cfg = load_config("exp1_set4")
    plan = plan_camera_motion(cfg.camera_motion.twist, 2.5, START, pm.DOWNWARD_START_Q, pm.DEFAULT_TOOL)
    config = PumaStationConfig(gains=replace(PumaStationConfig().gains, gravity_feedforward=gravity_feedforward))
    station = PumaStation(config, plan)
    q_plan = station.plant.q
    start = tuple(v + (0.4 if i == 4 else 0.0) for i, v in enumerate(q_plan))
    station.plant.reset(start)
    plant = pm.Puma560Plant(config.params, dt=config.dt, q0=start)
    encoders = JointEncoders(config.encoder_counts, config.params.gear_ratio)
    control = BackwardDifferenceVelocity(config.dt, config.control_velocity_cutoff_hz, n_joints=6)
    sent = BackwardDifferenceVelocity(config.dt, config.sent_velocity_cutoff_hz, n_joints=6)
    controller = Puma560JointController(config.dt, pm.Puma560Dynamics(config.params).gravity_floats, config.gains)
    q0 = encoders.read(q_plan)  # the station's estimates start from the plan's first pose
    control.update(q0)
    sent.update(q0)
    held, last = (0.0,) * 6, None
    for k, t in enumerate(plan.t[:2500]):
        if k % 400 in (398, 399):  # two missed periods now and then
            continue
        station.update(float(t))
        periods = 1 if last is None else k - last
        for _ in range(periods - 1):
            plant.step(held)
        q_d, qd_d, _ = plan.sample(float(t))
        q_m = encoders.read(plant.q)
        qd_m, qd_s = control.update(q_m, periods), sent.update(q_m, periods)
        held = controller.update(q_d, qd_d, q_m, qd_m)
        plant.step(held)
        last = k
        assert station.q_measured == q_m and station.qd_measured == qd_m and station.qd_sent == qd_s
        assert station.plant.q == plant.q and station.plant.qd == plant.qd and station.plant.qdd == plant.qdd
        assert station.controller.pid.last_tau == held and station.encoders.counts == encoders.counts
        assert station.lab_pose_quaternion == pm.camera_position_quaternion(q_m, config.tool_nominal)
        assert station.true_pose_quaternion == pm.camera_position_quaternion(plant.q, config.tool_true)
    pid = station.controller.pid
    assert pid.saturations == controller.pid.saturations and sum(pid.saturations) > 0
    assert pid.windup_holds == controller.pid.windup_holds and pid.integral == controller.pid.integral
    assert station.held_steps == 2 * 6
