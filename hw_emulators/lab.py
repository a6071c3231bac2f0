"""The emulated lab as one step object: both robots at 1 kHz and the ground truth the lab logged.

``EmulatedLab(config)`` takes the resolved experiment configuration (a dict of sections, see
``hw_emulators.scene.scenario``), lays the experiment out on the table, plans the camera motion, and builds the
PUMA and (for a moving target) two-link stations. ``update(t)`` steps both; ``ground_truth()`` is Section 5.1's
r_obj/cam = R^T (r_obj - r_cam) with the true camera twist and target velocity in the camera frame, from the
plants' true states and the true camera mount. The device processes and the lockstep runtime both drive it.
Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from hw_emulators.control.camera_motion import CameraMotionPlan, plan_camera_motion
from hw_emulators.control.puma_station import PumaStation, PumaStationConfig
from hw_emulators.control.two_link_station import TwoLinkStation, TwoLinkStationConfig
from hw_emulators.models import puma560, two_link
from hw_emulators.models.ground_truth import target_in_camera, target_velocity_in_camera
from hw_emulators.scene.scenario import Layout, Scenario


@dataclass(frozen=True)
class LabOptions:
    """Where the camera works and how the robots are built (defaults: the thesis's lab as emulated here).

    camera_path_centre_m: world point the middle of the camera's path is put at (in reach, clear of
    singularities); tool_nominal / tool_true: the camera mount the lab believed in / the real one (mount error).
    """

    camera_path_centre_m: tuple[float, float, float] = (0.5, 0.15, 0.2)
    two_link_base_offset_m: tuple[float, float] = (0.0, 0.45)
    tool_nominal: puma560.ToolTransform = puma560.DEFAULT_TOOL
    tool_true: puma560.ToolTransform = puma560.DEFAULT_TOOL
    dt: float = 1e-3
    ramp_time_s: float = 2.0

    @classmethod
    def from_dict(cls, lab: Mapping | None) -> LabOptions:
        if not lab:
            return cls()
        nominal = puma560.ToolTransform(lab["tool_s6_m"], lab["tool_a67_m"])
        true = puma560.ToolTransform(lab["tool_s6_m"], lab["tool_a67_m"], tuple(lab["mount_error_rpy_rad"]),
                                     tuple(lab["mount_error_offset_m"]))
        return cls(tuple(lab["camera_path_centre_m"]), tuple(lab["two_link_base_offset_m"]), nominal, true)


#: The camera's orientation at the downward start pose of ``puma560.DOWNWARD_START_Q``.
START_ROTATION = puma560.tool_pose(np.array(puma560.DOWNWARD_START_Q), puma560.DEFAULT_TOOL)[:3, :3]


@dataclass(frozen=True)
class LabSetup:
    """The experiment laid out on the lab's table, once, from the resolved config: what every device builds from.

    ``layout``: the camera's start pose, the marker plane, the target's start and world path, the two-link's base
    (``Layout.build``); ``two_link``: the arm that carries a moving target, its base turned to face the target's
    start (None when the target is fixed to the table)."""

    scenario: Scenario
    options: LabOptions
    layout: Layout
    two_link: two_link.TwoLinkParameters | None

    @classmethod
    def from_config(cls, config: Mapping, cache: dict | None = None) -> LabSetup:
        """The setup of ``config``; with ``cache`` (a dict shared by the devices of one process) it is built once
        for every device that asks with the same scenario and lab."""
        scenario = Scenario.from_dict(config)
        options = LabOptions.from_dict(config.get("lab"))
        key = ("lab setup", repr(scenario), repr(options))
        if cache is not None and key in cache:
            return cache[key]
        layout = Layout.build(scenario, options.camera_path_centre_m, START_ROTATION, options.two_link_base_offset_m,
                              options.ramp_time_s)
        arm = None
        if scenario.object_kind != "static":
            base, start = layout.two_link_base, layout.target_start
            arm = two_link.TwoLinkParameters(base_position_m=base,
                                             base_yaw_rad=math.atan2(start[1] - base[1], start[0] - base[0]))
        setup = cls(scenario, options, layout, arm)
        if cache is not None:
            cache[key] = setup
        return setup


class EmulatedLab:
    """Both robots of the lab stepped together; t = 0 is the start of the measured run."""

    def __init__(self, config: Mapping, plan: CameraMotionPlan | None = None) -> None:
        setup = LabSetup.from_config(config)
        self.scenario, self.options, self.layout = setup.scenario, setup.options, setup.layout
        o = self.options
        self.plan = plan or plan_camera_motion(self.scenario.twist, self.scenario.duration_s,
                                               self.layout.camera_start, puma560.DOWNWARD_START_Q, o.tool_nominal,
                                               dt=o.dt)
        self.puma = PumaStation(PumaStationConfig(dt=o.dt, tool_true=o.tool_true, tool_nominal=o.tool_nominal),
                                self.plan)
        self.moving = setup.two_link is not None
        self.two_link: TwoLinkStation | None = None
        if setup.two_link is not None:
            self.two_link = TwoLinkStation(TwoLinkStationConfig(dt=o.dt, ramp_time_s=o.ramp_time_s), setup.two_link,
                                           self.layout.target_path)
        self.start_time = min(float(self.plan.t[0]), self.two_link.start_time if self.two_link else 0.0)
        self.end_time = float(self.plan.t[-1])

    def update(self, t: float) -> None:
        """One 1 kHz tick of both robots at time t (s)."""
        self.puma.update(t)
        if self.two_link is not None:
            self.two_link.update(t)

    def target_world(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """The marker's true world position and velocity."""
        if self.two_link is None:
            return self.layout.target_start, (0.0, 0.0, 0.0)
        return self.two_link.target_position(), self.two_link.target_velocity()

    def ground_truth(self, exact: bool = False
                     ) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """(target in the camera frame, true v_c, true omega, target velocity in the camera frame).

        By default the target position is the lab's ground truth (Section 5.1): the robots' forward kinematics
        from their encoders, with the nominal camera mount. ``exact=True`` uses the plants' true states and the
        real mount (mount error included): where the camera really is. The twist is always the true one.
        """
        R_true, r_true, v_c, w_c = self.puma.true_state()
        R, r_cam = (R_true, r_true) if exact else self.puma.lab_pose()
        r_obj, v_obj = self.target_world() if exact else self._target_measured()
        return target_in_camera(R, r_cam, r_obj), v_c, w_c, target_velocity_in_camera(R_true, v_obj)

    def _target_measured(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        if self.two_link is None:
            return self.layout.target_start, (0.0, 0.0, 0.0)
        q_m = self.two_link.q_measured
        return (two_link.end_effector_position(q_m, self.two_link.params),
                self.two_link.target_velocity())

    def camera_pose(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """True camera rotation (row-major, world <- camera) and projection centre, for the renderer."""
        R, r_cam, _, _ = self.puma.true_state()
        return R, r_cam

    def run_until(self, t_end: float, on_tick=None) -> None:
        """Step from ``start_time`` to ``t_end`` (tests and batch runs); ``on_tick(t)`` after each tick."""
        dt = self.options.dt
        n0 = round(self.start_time / dt)
        for k in range(n0, round(t_end / dt) + 1):
            t = k * dt
            self.update(t)
            if on_tick is not None:
                on_tick(t)
