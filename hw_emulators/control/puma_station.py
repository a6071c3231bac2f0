"""The PUMA workstation's 1 kHz loop as a step object: the thesis's QNX PC running Qmotor (Section 5.1).

Per tick (``update(t)``): read the encoders (quantised joint angles), estimate joint velocities by backward
difference and a first-order filter, run the PID (with gravity feedforward) on the planned joint trajectory,
apply the torques to the rigid-body plant. The camera velocities it sends over serial are computed, as in the
lab, from the *measured* joints and the *nominal* tool transform (the lab did not know its camera-mount error):
``sent_twist``. The true camera pose and twist, from the plant's state and the true tool (with the mount
error), are kept for ground truth: ``true_pose`` and ``true_twist``.

Built once from ``PumaStationConfig`` and a ``CameraMotionPlan``; no allocation beyond float tuples per tick,
counters for tracking error, saturation and timing. Pure: no I/O, no clock (``time.perf_counter_ns`` only to
time itself).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from hw_emulators.control.camera_motion import CameraMotionPlan
from hw_emulators.control.pid import PUMA560_PID_GAINS, Puma560JointController, Puma560PIDGains
from hw_emulators.control.station import StationBook
from hw_emulators.models import puma560
from hw_emulators.models.encoder import BackwardDifferenceVelocity, JointEncoders


@dataclass(frozen=True)
class PumaStationConfig:
    """dt: control period (s); tool_true: the real camera mount (with its error); tool_nominal: what the lab
    believed (used for the velocities it sends); encoder_counts: counts per motor revolution per joint;
    control_velocity_cutoff_hz: the PID's velocity filter; sent_velocity_cutoff_hz: the filter on the joint
    velocities behind the camera twist sent over serial."""

    dt: float = 1e-3
    tool_true: puma560.ToolTransform = puma560.DEFAULT_TOOL
    tool_nominal: puma560.ToolTransform = puma560.DEFAULT_TOOL
    encoder_counts: tuple[int, ...] = (1000, 800, 1000, 1000, 1000, 1000)
    control_velocity_cutoff_hz: float = 50.0
    sent_velocity_cutoff_hz: float = 10.0
    gains: Puma560PIDGains = field(default_factory=lambda: PUMA560_PID_GAINS)
    params: puma560.Puma560Parameters = field(default_factory=puma560.Puma560Parameters)


class PumaStation(StationBook):
    """Plant + encoders + velocity estimates + PID following a camera-motion plan, stepped at 1 kHz."""

    def __init__(self, config: PumaStationConfig, plan: CameraMotionPlan) -> None:
        self.config = config
        self.plan = plan
        self.dynamics = puma560.Puma560Dynamics(config.params)
        q_start, _, _ = plan.sample(plan.t[0])
        self.plant = puma560.Puma560Plant(config.params, dt=config.dt, q0=tuple(float(v) for v in q_start))
        self.encoders = JointEncoders(config.encoder_counts, config.params.gear_ratio)
        self.control_velocity = BackwardDifferenceVelocity(config.dt, config.control_velocity_cutoff_hz, n_joints=6)
        self.sent_velocity = BackwardDifferenceVelocity(config.dt, config.sent_velocity_cutoff_hz, n_joints=6)
        self.controller = Puma560JointController(config.dt, self.dynamics.gravity_floats, config.gains)
        puma560.load_kernels(self.dynamics)  # before the loop: its first tick must not compile them
        q_m = self.encoders.read(self.plant.q)
        self.control_velocity.reset()
        self.sent_velocity.reset()
        self.control_velocity.update(q_m)
        self.sent_velocity.update(q_m)
        self.q_measured = q_m
        self.qd_measured = (0.0,) * 6
        self.qd_sent = (0.0,) * 6
        self._init_book(config.dt)

    def update(self, t: float) -> None:
        """One control tick at time t (s, the plan's clock: 0 is the start of the measured run).

        After missed control periods the plant first takes one step per missed period with the last torque held
        (``StationBook``), and the velocity estimates difference over the periods that passed.
        """
        start = time.perf_counter_ns()
        q_d, qd_d, _ = self.plan.sample(t)
        if self._stop is not None:
            q_d, qd_d = self._stop_setpoint(t)
        periods = self._catch_up(t)
        q_m = self.encoders.read(self.plant.q)
        qd_m = self.control_velocity.update(q_m, periods)
        self.qd_sent = self.sent_velocity.update(q_m, periods)
        tau = self.controller.update(q_d, qd_d, q_m, qd_m)
        self._apply(tau)
        self.q_measured, self.qd_measured = q_m, qd_m
        self._close_tick(q_d, q_m, start)

    def begin_controlled_stop(self, t: float, deceleration: float = 0.5) -> None:
        """Bring the arm to rest from where the plan has it at t (rad/s^2 per joint), then hold it."""
        q_d, qd_d, _ = self.plan.sample(t)
        self.begin_stop(t, q_d, qd_d, deceleration)

    def sent_twist(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(v_c, omega) in the camera frame from the measured joints and the nominal tool: what goes on serial."""
        _, _, _, _, v_c, w_c = puma560.camera_state_floats(self.q_measured, self.qd_sent, self.config.tool_nominal)
        return v_c, w_c

    def lab_pose(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(R row-major, camera position) as the lab computed them: measured joints and the nominal tool."""
        return puma560.camera_pose_floats(self.q_measured, self.config.tool_nominal)

    def true_pose(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(R row-major, camera position) of the real camera (plant state, true mount): what the camera sees from."""
        return puma560.camera_pose_floats(self.plant.q, self.config.tool_true)

    def true_state(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """(R world <- camera row-major, camera position, v_c, omega) from the plant and the true tool."""
        rc, pc, _, _, v_c, w_c = puma560.camera_state_floats(self.plant.q, self.plant.qd, self.config.tool_true)
        return rc, pc, v_c, w_c
