"""Ground truth as the lab computed it (Jang 2012, Section 5.1), in plain floats for the 1 kHz loop.

    r_obj/cam = R^T (r_obj - r_cam)

with R the camera's rotation in the world (from the PUMA's forward kinematics and the tool transform) and
r_obj, r_cam world positions (the two-link's forward kinematics, the camera's projection centre). Also the
true camera twist and the true target velocity, both in the camera frame (Eq. 2-3: v_c, omega relative to
the world, expressed in the camera frame). Pure: no I/O, no numpy in the per-tick path.
"""

from __future__ import annotations

from collections.abc import Sequence

Vec3 = tuple[float, float, float]


def to_camera(R_row_major: Sequence[float], v: Sequence[float]) -> Vec3:
    """R^T v for a row-major 3x3 rotation R (world <- camera)."""
    r = R_row_major
    return (r[0] * v[0] + r[3] * v[1] + r[6] * v[2],
            r[1] * v[0] + r[4] * v[1] + r[7] * v[2],
            r[2] * v[0] + r[5] * v[1] + r[8] * v[2])


def target_in_camera(R_row_major: Sequence[float], r_cam: Sequence[float], r_obj: Sequence[float]) -> Vec3:
    """r_obj/cam = R^T (r_obj - r_cam) (Section 5.1)."""
    return to_camera(R_row_major, (r_obj[0] - r_cam[0], r_obj[1] - r_cam[1], r_obj[2] - r_cam[2]))


def target_velocity_in_camera(R_row_major: Sequence[float], v_obj_world: Sequence[float]) -> Vec3:
    """The target's velocity relative to the world, in the camera frame (v_p of Eq. 2-2)."""
    return to_camera(R_row_major, v_obj_world)
