"""The two-link workstation's 1 kHz loop as a step object: the second QNX PC running RISE (Section 5.1).

Per tick: read the (direct-drive) encoders, run the RISE controller on the joint reference of the target's
path (the controller differences the measured angles itself), apply the torques to the plant. The target's
true world position and velocity come from the plant's state (ground truth); the measured ones from the
encoders. Built once; counters for tracking error and saturation. Pure: no I/O, no clock.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from hw_emulators.control.rise import Encoder, RiseController, difference_kernel, encoder_kernel, rise_kernel
from hw_emulators.control.station import StationBook
from hw_emulators.control.target_trajectory import JointTrajectory
from hw_emulators.models import two_link
from hw_emulators.models.compiled import kernel
from hw_emulators.models.two_link import rk4_kernel, tip_kernel
from rt_pipeline.errors import LabError


@dataclass(frozen=True)
class TwoLinkStationConfig:
    dt: float = 1e-3
    ramp_time_s: float = 2.0
    elbow: str = "up"
    counts_per_revolution: int = 2**18


class TwoLinkStation(StationBook):
    """Plant + encoder + RISE following a target path; ``update(t)`` with t on the experiment's clock.

    The reference starts at rest at ``-ramp_time_s`` (``start_time``): run ``update`` from there. ``LabError`` when
    the arm cannot reach the path's start, or (from ``update``) a later point of it.
    """

    def __init__(self, config: TwoLinkStationConfig, params: two_link.TwoLinkParameters, path: object) -> None:
        self.config = config
        self.params = params
        self.start_time = -config.ramp_time_s
        try:
            self.trajectory = JointTrajectory(path, params, config.elbow, config.ramp_time_s, self.start_time)
        except ValueError as exc:
            raise LabError(f"the two-link robot cannot carry the target from its start (lab.two_link_base_offset_m, "
                           f"scene.target_start_in_camera_m, object_motion): {exc}") from None
        q0 = self.trajectory.initial_joint_position
        self.plant = two_link.TwoLinkPlant(params, dt=config.dt, q0=q0)
        self.encoder = Encoder(config.counts_per_revolution)
        self.controller = RiseController(dt=config.dt)
        self.q_measured = self.encoder.measure(self.plant.q)
        self.tip_measured = two_link.end_effector_position(self.q_measured, params)  # the target, from q_measured
        self.tip_true = self.plant.end_effector_position()  # ... and from the plant (ground truth)
        velocity = self.controller.velocity_estimator
        # the fused tick's constants (the parts' own, see _control_tick_kernel)
        self._constants = (self.encoder.constants, velocity.gain, 1.0 / velocity.dt, self.controller.constants,
                           *self.plant.constants, params.arm)  # type: ignore[attr-defined]
        # load the fused tick now (compile it, on a fresh checkout: seconds), not in a real-time loop's first tick
        q1, q2 = (float(v) for v in self.plant.q)
        _control_tick_kernel(q1, q2, 0.0, 0.0, q1, q2, 0.0, 0.0, False, 0.0, 0.0, *velocity.velocity, False, 0.0, 0.0,
                             *self.controller.integral, *self._constants)
        self._init_book(config.dt)

    def update(self, t: float) -> None:
        """One tick: the reference, then encoder, velocity estimate, RISE, one plant step and the target's
        position measured and true, in one compiled call (``_control_tick_kernel``); each part keeps its state
        and counters as if stepped on its own."""
        start = time.perf_counter_ns()
        try:
            q_d, qd_d, _ = self.trajectory.sample(t)
        except ValueError as exc:  # the path leaves the arm's reach or passes a singular configuration
            raise LabError(f"the two-link robot cannot carry the target along this path at t = {t:.3f} s "
                           f"(lab.two_link_base_offset_m, scene.target_start_in_camera_m, object_motion): {exc}"
                           ) from None
        if self._stop is not None:
            q_d, qd_d = self._stop_setpoint(t)
        self._catch_up(t)
        plant, controller = self.plant, self.controller
        velocity = controller.velocity_estimator
        previous, e20 = velocity.last_measured, controller.e2_0
        (q_m, v, rise, state, self.tip_measured, self.tip_true) = _control_tick_kernel(
            q_d[0], q_d[1], qd_d[0], qd_d[1], *plant.q, *plant.qd, previous is not None,
            *(previous or (0.0, 0.0)), *velocity.velocity, e20 is not None, *(e20 or (0.0, 0.0)),
            *controller.integral, *self._constants)
        self.encoder.reads += 1
        velocity.absorb(q_m, v)
        controller.qd_estimate = velocity.velocity
        controller.absorb(rise, start)
        self._held_torque = controller.tau
        plant.absorb(state, start)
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


@kernel
def _control_tick_kernel(q_d1, q_d2, qd_d1, qd_d2, q1, q2, w1, w2, has_previous, p1, p2, v1, v2, has_e20, e201,
                         e202, integral1, integral2, encoder, gain, inv_dt, rise, plant_p, h, substeps, arm):
    """The station's tick after the reference, from its parts' kernels: (q_measured, velocity estimate,
    ``rise_kernel``'s result, ``rk4_kernel``'s result, the target's position from q_measured and from the new
    plant state). The first tick (no previous angle) keeps the estimator's velocity, as
    ``DifferenceVelocityEstimator`` does."""
    qm1, qm2 = encoder_kernel(q1, q2, encoder)
    if has_previous:
        v1, v2 = difference_kernel(qm1, qm2, p1, p2, v1, v2, gain[0], gain[1], inv_dt)
    out = rise_kernel(q_d1, q_d2, qd_d1, qd_d2, qm1, qm2, v1, v2, has_e20, e201, e202, integral1, integral2, rise,
                      False, 0.0, 0.0)
    state = rk4_kernel(plant_p, q1, q2, w1, w2, out[0], out[1], h, substeps)
    return ((qm1, qm2), (v1, v2), out, state, tip_kernel(qm1, qm2, arm), tip_kernel(state[0], state[1], arm))
