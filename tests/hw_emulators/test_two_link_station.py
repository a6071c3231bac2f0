"""The two-link station's fused, compiled tick is its parts stepped one by one: trajectory, encoder, RISE with its
velocity estimate, plant, the target's position measured and true."""

from __future__ import annotations

import math

from hw_emulators.control.rise import Encoder, RiseController
from hw_emulators.control.target_trajectory import CirclePath, JointTrajectory
from hw_emulators.control.two_link_station import TwoLinkStation, TwoLinkStationConfig
from hw_emulators.models.two_link import DEFAULT_PARAMETERS, TwoLinkPlant, end_effector_position, workspace_centre


def test_fused_tick_is_the_parts_stepped_one_by_one() -> None:
    """Bit for bit over 4 s: a large start error (the elbow's torque clips, the integral is held), and missed
    periods (the plant steps on with the torque held, the velocity differences over one period as the parts do)."""
    cfg = TwoLinkStationConfig()
    path = CirclePath(workspace_centre(), 0.1, 0.75)
    station = TwoLinkStation(cfg, DEFAULT_PARAMETERS, path)
    start = (station.plant.q[0] + 1.0, station.plant.q[1] - 1.2)
    station.plant.reset(start)
    trajectory = JointTrajectory(path, DEFAULT_PARAMETERS, cfg.elbow, cfg.ramp_time_s, -cfg.ramp_time_s)
    plant = TwoLinkPlant(DEFAULT_PARAMETERS, dt=cfg.dt, q0=start)
    encoder, controller = Encoder(cfg.counts_per_revolution), RiseController(dt=cfg.dt)
    held = (0.0, 0.0)
    k, last = 0, None
    while k < 4000:
        t = -cfg.ramp_time_s + k * cfg.dt
        station.update(t)
        q_d, qd_d, _ = trajectory.sample(t)
        if last is not None:
            for _ in range(k - last - 1):
                plant.step(held)
        q_m = encoder.measure(plant.q)
        held = controller.update(q_d, qd_d, q_m)
        plant.step(held)
        assert station.q_measured == q_m and station.controller.tau == held
        assert station.controller.qd_estimate == controller.qd_estimate
        assert station.plant.q == plant.q and station.plant.qd == plant.qd and station.plant.qdd == plant.qdd
        assert station.tip_measured == end_effector_position(q_m) and station.tip_true == plant.end_effector_position()
        last = k
        k += 3 if k % 700 == 699 else 1
    assert station.controller.saturations == controller.saturations > 0
    assert station.controller.saturations_per_joint == controller.saturations_per_joint
    assert station.controller.integral == controller.integral and station.controller.e2_0 == controller.e2_0
    assert station.held_steps == 2 * (4000 // 700) and station.plant.ticks == plant.ticks
    assert math.isfinite(station.tracking_error_rms)
