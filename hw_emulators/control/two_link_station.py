"""The two-link workstation's 1 kHz loop as a step object: the second QNX PC running RISE (Section 5.1).

Per tick: read the (direct-drive) encoders, run the RISE controller on the joint reference of the target's
path (the controller differences the measured angles itself), apply the torques to the plant. The target's
true world position and velocity come from the plant's state (ground truth); the measured ones from the
encoders. Built once; counters for tracking error and saturation. Pure: no I/O, no clock.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from hw_emulators.control.rise import Encoder, RiseController
from hw_emulators.control.station import StationBook
from hw_emulators.control.target_trajectory import JointTrajectory
from hw_emulators.models import two_link


@dataclass(frozen=True)
class TwoLinkStationConfig:
    dt: float = 1e-3
    ramp_time_s: float = 2.0
    elbow: str = "up"
    counts_per_revolution: int = 2**18


class TwoLinkStation(StationBook):
    """Plant + encoder + RISE following a target path; ``update(t)`` with t on the experiment's clock.

    The reference starts at rest at ``-ramp_time_s`` (``start_time``): run ``update`` from there.
    """

    def __init__(self, config: TwoLinkStationConfig, params: two_link.TwoLinkParameters, path: object) -> None:
        self.config = config
        self.params = params
        self.start_time = -config.ramp_time_s
        self.trajectory = JointTrajectory(path, params, config.elbow, config.ramp_time_s, self.start_time)
        q0 = self.trajectory.initial_joint_position
        self.plant = two_link.TwoLinkPlant(params, dt=config.dt, q0=q0)
        self.encoder = Encoder(config.counts_per_revolution)
        self.controller = RiseController(dt=config.dt)
        self.q_measured = self.encoder.measure(self.plant.q)
        self._init_book(config.dt)

    def update(self, t: float) -> None:
        start = time.perf_counter_ns()
        q_d, qd_d, _ = self.trajectory.sample(t)
        if self._stop is not None:
            q_d, qd_d = self._stop_setpoint(t)
        self._catch_up(t)
        q_m = self.encoder.measure(self.plant.q)
        tau = self.controller.update(q_d, qd_d, q_m)
        self._apply(tau)
        self.q_measured = q_m
        self._close_tick(q_d, q_m, start)

    def begin_controlled_stop(self, t: float, deceleration: float = 0.5) -> None:
        """Bring the arm to rest from where its trajectory has it at t (rad/s^2 per joint), then hold it."""
        q_d, qd_d, _ = self.trajectory.sample(t)
        self.begin_stop(t, q_d, qd_d, deceleration)

    def target_position(self) -> tuple[float, float, float]:
        """The marker's true world position (the plant's end effector)."""
        return self.plant.end_effector_position()

    def target_velocity(self) -> tuple[float, float, float]:
        return self.plant.end_effector_velocity()
