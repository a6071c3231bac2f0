"""What an experiment asks of the emulated lab, and where things stand on the table.

The emulators read their part of an experiment from the resolved configuration the launcher hands them (a
plain dict of the config's sections: ``rt_pipeline.config.ExperimentConfig.to_dict()``); they do not import
the workstation's loader. ``Scenario.from_dict`` takes the sections it needs:

- ``camera_motion``: the camera twist u(t) = nominal + amplitude sin(2 pi t / period + phase), camera frame;
- ``object_motion``: the target's motion, with directions and phases in the camera's axes at t = 0 (so the
  same config means the same relative motion whatever the world layout);
- ``scene``: the camera's height above the target and the target's X, Y in the camera frame at t = 0;
- ``experiment.duration_s``.

``Layout`` places it all in the world frame F (the PUMA's base frame, Section 4.1): the camera's start pose
(looking straight down, centred on its path so the arm stays clear of singularities), the marker plane, the
two-link's base (beside the target's path) and the target's path in the world for the two-link's controller.
Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from hw_emulators.control import target_trajectory as paths
from hw_emulators.control.camera_motion import centred_start
from rt_pipeline.wire.profiles import sinusoid_twist

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Scenario:
    duration_s: float
    linear_mps: Vec3
    angular_radps: Vec3
    linear_amplitude_mps: Vec3
    angular_amplitude_radps: Vec3
    linear_phase_rad: Vec3
    angular_phase_rad: Vec3
    period_s: float
    object_kind: str
    object_direction: tuple[float, float]
    object_amplitude_m: float
    object_period_s: float
    object_radius_m: float
    object_radius_rate_mps: float
    object_angular_rate_radps: float
    camera_height_m: float
    target_start_in_camera_m: tuple[float, float]

    @classmethod
    def from_dict(cls, cfg: Mapping) -> Scenario:
        cm, om, sc = cfg["camera_motion"], cfg["object_motion"], cfg["scene"]
        return cls(
            float(cfg["experiment"]["duration_s"]),
            tuple(cm["linear_mps"]), tuple(cm["angular_radps"]), tuple(cm["linear_amplitude_mps"]),
            tuple(cm["angular_amplitude_radps"]), tuple(cm["linear_phase_rad"]), tuple(cm["angular_phase_rad"]),
            float(cm["period_s"]),
            om["kind"], tuple(om["direction"]), float(om["amplitude_m"]), float(om["period_s"]),
            float(om["radius_m"]), float(om["radius_rate_mps"]), float(om["angular_rate_radps"]),
            float(sc["camera_height_m"]), tuple(sc["target_start_in_camera_m"]),
        )

    def twist(self, t: float) -> tuple[float, float, float, float, float, float]:
        """The requested camera twist [v_c, omega] at t (camera frame, camera relative to the world)."""
        return sinusoid_twist(t, self.linear_mps, self.angular_radps, self.linear_amplitude_mps,
                              self.angular_amplitude_radps, self.linear_phase_rad, self.angular_phase_rad,
                              self.period_s)


@dataclass(frozen=True)
class _ShiftedPath:
    """``path`` delayed by ``shift_s``: sample(t) = path.sample(t - shift_s)."""

    path: object
    shift_s: float

    def sample(self, t: float):
        return self.path.sample(t - self.shift_s)

    @property
    def kernel_params(self) -> tuple:
        """The path's compiled form (``target_trajectory``: kind, parameters, time shift) with this delay."""
        kind, p, shift = self.path.kernel_params  # type: ignore[attr-defined]
        return kind, p, shift + self.shift_s


@dataclass(frozen=True)
class Layout:
    """World-frame placement of an experiment (metres, radians)."""

    camera_start: np.ndarray  # 4x4, world <- camera at t = 0
    marker_plane_z: float  # the target's height in the world (table top, or the arm's plane)
    target_start: Vec3
    two_link_base: Vec3
    target_path: object  # a target_trajectory path in world (x, y): follows the config exactly for t >= 0

    @classmethod
    def build(cls, scenario: Scenario, camera_path_centre: Vec3, camera_rotation: np.ndarray,
              two_link_base_offset: tuple[float, float] = (0.0, 0.45), ramp_time_s: float = 2.0) -> Layout:
        """The camera starts looking down with ``camera_rotation`` (world <- camera), placed so that the middle of
        its path is at ``camera_path_centre``; the target starts at ``target_start_in_camera_m`` below it; the
        two-link's base is ``two_link_base_offset`` from the target's start (in the camera's axes at t = 0)."""
        R0 = np.asarray(camera_rotation, dtype=float)
        T0 = centred_start(scenario.twist, scenario.duration_s, R0, np.asarray(camera_path_centre))
        X0, Y0 = scenario.target_start_in_camera_m
        start = T0[:3, 3] + R0 @ np.array([X0, Y0, scenario.camera_height_m])
        offset = R0 @ np.array([*two_link_base_offset, 0.0])
        base = (float(start[0] + offset[0]), float(start[1] + offset[1]), float(start[2]))
        path = _world_path(scenario, R0, (float(start[0]), float(start[1])), ramp_time_s)
        return cls(T0, float(start[2]), (float(start[0]), float(start[1]), float(start[2])), base, path)


def _world_path(s: Scenario, R0: np.ndarray, start: tuple[float, float], ramp_time_s: float) -> object:
    """The target's path in world (x, y). It is delayed by half the ramp, so that the two-link's time-scaled
    reference (``JointTrajectory`` started at -ramp_time_s, path time t + ramp/2 after its ramp) follows the
    configured motion exactly from t = 0, with the target at ``start`` then."""
    heading = math.atan2(R0[1, 0], R0[0, 0])  # the camera's x axis in the world at t = 0
    d = R0 @ np.array([s.object_direction[0], s.object_direction[1], 0.0])
    direction = math.atan2(d[1], d[0])
    # the camera turns about its optical axis at omega_z; its x axis turns in the world at (R0 e3)_z omega_z
    world_rate = float(R0[2, 2]) * s.angular_radps[2]
    shift = 0.5 * ramp_time_s
    if s.object_kind == "static":
        return paths.StaticPath(start)
    if s.object_kind == "line":
        path = paths.LinePath(start, direction, s.object_amplitude_m, s.object_period_s)
    elif s.object_kind == "camera_axis":
        path = paths.RotatingLinePath(start, heading, s.object_amplitude_m, s.object_period_s, world_rate)
    else:
        centre = (start[0] - s.object_radius_m * math.cos(heading), start[1] - s.object_radius_m * math.sin(heading))
        if s.object_kind == "spiral":
            path = paths.SpiralPath(centre, s.object_radius_m, s.object_radius_rate_mps, s.object_angular_rate_radps,
                                    heading)
        else:
            path = paths.CirclePath(centre, s.object_radius_m, s.object_angular_rate_radps, heading)
    return _ShiftedPath(path, shift)
