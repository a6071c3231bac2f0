"""Camera motion planning for the PUMA 560: from a camera-velocity profile to desired joint trajectories.

An experiment prescribes the camera's twist u(t) = [v_c, omega] in the camera frame over its run
[0, duration] (thesis Figs. 5-5 ff.). The plan is sampled every ``dt`` (1 ms, the PID's rate):

1. the start configuration q0 puts the camera at the configured start pose (looking down over the table),
   found by damped Newton iterations on the tool twist (``solve_pose``);
2. over [0, duration] the joints follow Eq. 4-6: qd = J^-1 [v_6; omega] with v_6 = v_tool - omega x
   (P_tool - P_6), the twist rotated into the world frame (v = R v_c, omega_w = R omega), integrated with the
   two-step Adams-Bashforth rule (explicit midpoint for the first step), one compiled Jacobian solve per sample
   (``puma560.joint_rate_for_camera_twist``);
3. a jerk-limited pre-roll (ruckig, position interface) brings the arm from rest to exactly (q0, qd(0),
   qdd(0)) at t = 0, and a post-roll (ruckig, velocity interface) brings it back to rest after the run, so the
   PID is never kicked and the measured window sees the profile itself, not a ramp.
Pure: no I/O, no clock. numpy is fine here: planning happens once, before the loop starts.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, RuckigError, Trajectory

from hw_emulators.models import puma560
from rt_pipeline.errors import LabError

Twist = Callable[[float], Sequence[float]]


@dataclass(frozen=True)
class RampLimits:
    """Joint limits for the pre- and post-roll (rad/s, rad/s^2, rad/s^3) and the pre-roll's lead time."""

    max_velocity: float = 0.5
    max_acceleration: float = 0.3
    max_jerk: float = 1.5
    lead_time_s: float = 1.5


@dataclass(frozen=True)
class CameraMotionPlan:
    """Desired joints sampled every dt from t[0] = -pre_roll to t[-1] = duration + post_roll (s)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tool: puma560.ToolTransform
    pre_roll_s: float
    duration_s: float
    post_roll_s: float
    min_manipulability: float
    damped_steps: int

    @property
    def twist_commanded(self) -> np.ndarray:
        """(n, 6) camera-frame twist (v_c, omega) the plan realises (the profile inside [0, duration]); made on
        first use, as only checks need it (some 10 000 forward kinematics)."""
        cached = self.__dict__.get("_twist")
        if cached is None:
            cached = np.array([puma560.camera_state_floats(self.q[i], self.qd[i], self.tool)[4:]
                               for i in range(self.t.size)]).reshape(-1, 6)
            object.__setattr__(self, "_twist", cached)
        return cached

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    def index_at(self, t: float) -> int:
        return int(round((t - self.t[0]) / self.dt))

    def sample(self, t: float) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """(q, qd, qdd) at t as plain floats (nearest sample; at rest before and after the plan).

        Plain floats, not numpy rows: the 1 kHz controller does scalar arithmetic on them, which is several
        times slower on numpy scalars (the tuples are made once per plan, on the first call)."""
        rows = self.__dict__.get("_rows")
        if rows is None:
            rows = (*(tuple(map(tuple, a.tolist())) for a in (self.q, self.qd, self.qdd)),
                    float(self.t[0]), self.dt, self.t.size - 1)
            object.__setattr__(self, "_rows", rows)
        q, qd, qdd, t0, dt, last = rows
        i = min(max(round((t - t0) / dt), 0), last)
        return q[i], qd[i], qdd[i]


def _rotation_error(R_target: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Axis-angle vector (world frame) of R_target R^T."""
    E = R_target @ R.T
    angle = math.acos(max(-1.0, min(1.0, (np.trace(E) - 1.0) / 2.0)))
    if angle < 1e-12:
        return np.zeros(3)
    axis = np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]]) / (2.0 * math.sin(angle))
    return angle * axis


def camera_path(twist: Twist, duration_s: float, R0: np.ndarray, dt: float = 0.01) -> np.ndarray:
    """Camera positions relative to its start (world frame) over the run, for a twist given in the camera frame:
    R' = R [omega]x, p' = R v_c (midpoint rule; used to place the start so the path stays in the workspace)."""
    R = np.array(R0, dtype=float)
    p = np.zeros(3)
    out = [p.copy()]
    for k in range(int(round(duration_s / dt))):
        u = np.asarray(twist((k + 0.5) * dt), dtype=float)
        w = u[3:] * dt
        angle = float(np.linalg.norm(w))
        K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
        half = np.eye(3) + 0.5 * K
        p = p + (R @ half) @ u[:3] * dt
        if angle > 0:
            K /= angle
            R = R @ (np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K)
        out.append(p.copy())
    return np.array(out)


def centred_start(twist: Twist, duration_s: float, R0: np.ndarray, path_centre: np.ndarray) -> np.ndarray:
    """World <- camera start pose (4x4) with orientation R0, placed so that the middle of the camera's path
    over the run (the mid-point of its bounding box) is at ``path_centre``."""
    path = camera_path(twist, duration_s, R0)
    middle = 0.5 * (path.min(axis=0) + path.max(axis=0))
    T = np.eye(4)
    T[:3, :3] = R0
    T[:3, 3] = np.asarray(path_centre, dtype=float) - middle
    return T


def solve_pose(T_target: np.ndarray, q_guess: Sequence[float], tool: puma560.ToolTransform,
               tol: float = 1e-12, max_iter: int = 200) -> np.ndarray:
    """Joint angles putting the tool (camera) frame at T_target (world <- camera), from q_guess."""
    q = np.array(q_guess, dtype=float)
    for _ in range(max_iter):
        T = puma560.tool_pose(q, tool)
        dp = T_target[:3, 3] - T[:3, 3]
        dr = _rotation_error(T_target[:3, :3], T[:3, :3])
        if max(np.max(np.abs(dp)), np.max(np.abs(dr))) < tol:
            return q
        step, _ = puma560.inverse_velocity(q, dp, dr, tool)
        q = q + np.asarray(step)
    raise ValueError(f"no joint solution for the camera start pose near {list(np.round(q_guess, 3))} "
                     f"(residual {np.linalg.norm(dp):.3g} m, {np.linalg.norm(dr):.3g} rad): is it within reach?")


def plan_camera_motion(twist: Twist, duration_s: float, T_start: np.ndarray, q_guess: Sequence[float],
                       tool: puma560.ToolTransform, dt: float = 1e-3, limits: RampLimits | None = None
                       ) -> CameraMotionPlan:
    """The full plan (pre-roll, profile, post-roll) for a camera twist profile u(t), t in [0, duration_s].
    ``LabError`` when the PUMA cannot follow it (no joint solution for the start pose, ramps beyond the limits)."""
    try:
        return _plan(twist, duration_s, T_start, q_guess, tool, dt, limits or RampLimits())
    except (ValueError, RuckigError) as exc:
        text = (str(exc).strip().splitlines() or [type(exc).__name__])[-1].replace("[ruckig] ", "ruckig: ")
        raise LabError(f"the PUMA cannot follow this camera motion (camera_motion, scene.camera_height_m, "
                       f"lab.camera_path_centre_m): {text}") from None


def _plan(twist: Twist, duration_s: float, T_start: np.ndarray, q_guess: Sequence[float],
          tool: puma560.ToolTransform, dt: float, limits: RampLimits) -> CameraMotionPlan:
    q0 = solve_pose(T_start, q_guess, tool)
    n = int(round(duration_s / dt))
    q = np.empty((n + 1, 6))
    qd = np.empty((n + 1, 6))
    q[0] = q0
    min_manip = math.inf
    damped = 0
    for k in range(n + 1):
        t = k * dt
        rate, manip = puma560.joint_rate_for_camera_twist(q[k], twist(t), tool)
        qd[k] = rate
        min_manip = min(min_manip, manip)
        damped += int(manip < puma560.DEFAULT_MIN_MANIPULABILITY)
        if k == n:
            break
        # q' = J^-1(q) u(t) by two-step Adams-Bashforth (explicit midpoint for the first step): O(dt^2) in the
        # pose (below 1e-7 rad over a run) with one Jacobian solve per sample, while the twist at each sample is
        # exact for the planned q, which is what the PID follows
        if k == 0:
            mid, _ = puma560.joint_rate_for_camera_twist(q[0] + 0.5 * dt * rate, twist(0.5 * dt), tool)
            q[1] = q[0] + dt * mid
        else:
            q[k + 1] = q[k] + dt * (1.5 * rate - 0.5 * qd[k - 1])
    qdd = np.gradient(qd, dt, axis=0, edge_order=2)

    pre = _pre_roll(q0, qd[0], qdd[0], limits)
    post = _post_roll(q[-1], qd[-1], qdd[-1], limits)
    # the pre-roll is sampled on the same grid (t = -m dt), starting at rest just before its trajectory begins
    m = int(math.ceil(pre.duration / dt))
    pre_t = -dt * np.arange(m, 0, -1)
    pre_q, pre_qd, pre_qdd = _sample(pre, np.maximum(pre_t + pre.duration, 0.0))
    post_t = (np.arange(1, int(math.ceil(post.duration / dt)) + 2)) * dt
    post_q, post_qd, post_qdd = _sample(post, np.minimum(post_t, post.duration))
    times = np.concatenate([pre_t, np.arange(n + 1) * dt, duration_s + post_t])
    all_q = np.vstack([pre_q, q, post_q])
    all_qd = np.vstack([pre_qd, qd, post_qd])
    all_qdd = np.vstack([pre_qdd, qdd, post_qdd])
    return CameraMotionPlan(times, all_q, all_qd, all_qdd, tool, m * dt, duration_s, post.duration,
                            min_manip, damped)


def camera_twist(q: Sequence[float], qd: Sequence[float], tool: puma560.ToolTransform) -> np.ndarray:
    v, w = puma560.camera_twist_in_camera_frame(q, qd, tool)
    return np.concatenate([np.asarray(v, dtype=float), np.asarray(w, dtype=float)])


def _limits(inp: InputParameter, limits: RampLimits) -> None:
    inp.max_velocity = [limits.max_velocity] * 6
    inp.max_acceleration = [limits.max_acceleration] * 6
    inp.max_jerk = [limits.max_jerk] * 6


def _pre_roll(q0: np.ndarray, qd0: np.ndarray, qdd0: np.ndarray, limits: RampLimits) -> Trajectory:
    """From rest at q0 - qd0 * lead / 2 (the distance a linear ramp over ``lead`` covers) to (q0, qd0, qdd0)."""
    inp = InputParameter(6)
    inp.current_position = list(q0 - qd0 * limits.lead_time_s / 2.0)
    inp.current_velocity = [0.0] * 6
    inp.current_acceleration = [0.0] * 6
    inp.target_position = list(q0)
    inp.target_velocity = list(qd0)
    inp.target_acceleration = list(qdd0)
    _limits(inp, limits)
    return _calculate(inp, "pre-roll")


def _post_roll(q1: np.ndarray, qd1: np.ndarray, qdd1: np.ndarray, limits: RampLimits) -> Trajectory:
    inp = InputParameter(6)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position = list(q1)
    inp.current_velocity = list(qd1)
    inp.current_acceleration = list(qdd1)
    inp.target_velocity = [0.0] * 6
    inp.target_acceleration = [0.0] * 6
    _limits(inp, limits)
    return _calculate(inp, "post-roll")


def _calculate(inp: InputParameter, what: str) -> Trajectory:
    trajectory = Trajectory(6)
    result = Ruckig(6).calculate(inp, trajectory)
    if result not in (Result.Working, Result.Finished):
        raise ValueError(f"ruckig could not plan the {what}: {result} (limits too tight for the profile?)")
    return trajectory


def _sample(trajectory: Trajectory, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q, qd, qdd = [], [], []
    for t in times:
        p, v, a = trajectory.at_time(float(t))
        q.append(p)
        qd.append(v)
        qdd.append(a)
    return np.array(q).reshape(-1, 6), np.array(qd).reshape(-1, 6), np.array(qdd).reshape(-1, 6)
