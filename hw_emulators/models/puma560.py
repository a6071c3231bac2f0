"""PUMA 560 arm that carries the camera: kinematics (Jang 2012, Chapter 4) and rigid-body dynamics (AKB 1986).

Datasheet
=========

Kinematics (thesis Section 4.1, Table 4-1, Eqs. 4-1 to 4-6)
-----------------------------------------------------------
Crane & Duffy notation, which is Craig's modified Denavit-Hartenberg convention. The transform from joint frame
``j`` to joint frame ``i = j - 1`` is Eq. 4-2::

    i_jT = [[c_j,       -s_j,       0,      a_ij       ],
            [s_j c_ij,   c_j c_ij, -s_ij,  -s_ij S_j   ],
            [s_j s_ij,   c_j s_ij,  c_ij,   c_ij S_j   ],
            [0,          0,         0,      1          ]]      = Rx(alpha_ij) Tx(a_ij) Rz(theta_j) Tz(S_j)

and ``F_1T = Rz(phi1)`` (no offset): the world frame F has its origin where joint axis 1 meets the line of link
a12 (the shoulder, since a12 = 0) and its z axis along joint axis 1 (up). ``F_6T = F_1T 1_2T ... 5_6T`` (Eq. 4-1).

=========  ============  ===========  =====================================================================
joint j    a_(j-1)j (m)  alpha (deg)  S_j (m)
=========  ============  ===========  =====================================================================
1 (phi1)   0 (F_1T)      0 (F_1T)     0 (F_1T has no offset)
2          a12 = 0       -90          S2 = 0.1505
3          a23 = 0.4318    0          S3 = 0
4          a34 = -0.0191  90          S4 = 0.4331
5          a45 = 0       -90          S5 = 0
6          a56 = 0        90          S6: not in Table 4-1; 0 here, the camera offset is in ``ToolTransform``
=========  ============  ===========  =====================================================================

Source: Table 4-1 of the thesis (lengths converted from cm to m), also ``thesis_data.toml`` ``[puma560]``.
Joint variables: phi1, theta2 ... theta6 (radians), here ``q[0] ... q[5]``. At q = 0 the upper arm points
along +x (horizontal), the forearm straight up (+z), the wrist (joints 4-6 intersect, 0.4331 m above the elbow)
at (0.4127, 0.1505, 0.4331) m, joint axis 6 along +z: the "L-shaped" zero pose of the AKB model.
theta2 > 0 lowers the upper arm (rotation about +y at phi1 = 0). Singularities: wrist (theta5 = 0, axes 4 and 6
aligned), elbow (forearm in line with the upper arm, theta3 = atan2(-0.0191, 0.4331) + 90 deg, about 87.5
deg), shoulder (wrist centre on axis 1).

Camera (tool). The thesis (Fig. 4-1, Assumption 4) puts the camera's projection centre at S6 along joint axis 6
(the optical axis, camera z) and a67 along the image x axis, which is joint frame 6's x axis (along link a67).
Neither number is given; ``ToolTransform`` carries them and a small mount error (rotation and offset, applied in
the camera frame), which is what makes the thesis optimise Kc (Section 5.1). ``DEFAULT_TOOL``: s6 = 0.15 m
(flange 0.056 m from the wrist centre, Corke 1996 Table 2.1, plus a bracket and a lens), a67 = 0.05 m.
Camera frame C: z along the optical axis (S6), x along the image u axis (a67), y = z x x (image v axis).

Dynamics (inertial parameters: Armstrong, Khatib and Burdick 1986)
------------------------------------------------------------------
B. Armstrong, O. Khatib, J. Burdick, "The explicit dynamic model and inertial parameters of the PUMA 560 arm",
Proc. IEEE ICRA 1986, pp. 510-518, as tabulated in the Robotics Toolbox for MATLAB (P. Corke), model
``mdl_puma560akb.m`` ("Puma560-AKB"); the tests hold them against ``tests/data/published_robot_parameters.toml``.

=====  ========  ======================  =================================  ===========  =========
link   mass kg   COM in AKB frame (m)    I about COM (Ixx,Iyy,Izz) kg m^2   Jm kg m^2    G
=====  ========  ======================  =================================  ===========  =========
1      0         (0, 0, 0)               (0, 0, 0.35)                       291e-6       -62.6111
2      17.4      (0.068, 0.006, -0.016)  (0.13, 0.524, 0.539)               409e-6       107.815
3      4.8       (0, -0.070, 0.014)      (0.066, 0.0125, 0.066)             299e-6       -53.7063
4      0.82      (0, 0, -0.019)          (1.8e-3, 1.8e-3, 1.3e-3)           35e-6        76.0364
5      0.34      (0, 0, 0)               (0.3e-3, 0.3e-3, 0.4e-3)           35e-6        71.923
6      0.09      (0, 0, 0.032)           (0.15e-3, 0.15e-3, 0.04e-3)        35e-6        76.686
=====  ========  ======================  =================================  ===========  =========

(products of inertia are zero in the table). G is the gear ratio, motor turns per joint turn, signed; the
motor rotor inertia is reflected to the joint as G^2 Jm on the diagonal of the mass matrix (as the Toolbox
does; the rotors' gyroscopic coupling is neglected, as there).

Friction (motor referenced, Corke and Armstrong-Helouvry, "A search for consensus among model parameters
reported for the PUMA 560 robot", ICRA 1994, as tabulated in the Robotics Toolbox for Python ``Puma560``):

=====  =================  ==============  ==============
joint  B (N m s/rad)      Tc+ (N m)       Tc- (N m)
=====  =================  ==============  ==============
1      1.48e-3            0.395           -0.435
2      0.817e-3           0.126           -0.071
3      1.38e-3            0.132           -0.105
4      71.2e-6            11.2e-3         -16.9e-3
5      82.6e-6            9.26e-3         -14.5e-3
6      36.7e-6            3.96e-3         -10.5e-3
=====  =================  ==============  ==============

At the joint (power balance, motor speed = G qd, joint torque = G motor torque) the friction torque that the
drive must overcome is ``B G^2 qd + |G| Tc(sign(G qd)) tanh(qd / w)``, with Tc+ used when the motor turns
positively and |Tc-| when it turns negatively. The Coulomb step is smoothed by ``tanh(qd / w)`` with the joint
velocity width ``w = coulomb_velocity_width_rad_s`` = 0.01 rad/s (0.6-1.1 rad/s at the motors; full Coulomb
torque from about 0.03 rad/s = 1.7 deg/s), so that the plant is not stiff; the plant also treats friction
linearly implicitly (its slope is added to the mass matrix times dt), so a narrower width stays stable.
Joint-side Coulomb torques (qd > 0 / qd < 0): 27.2/24.7, 13.6/7.7, 5.6/7.1, 0.85/1.29, 0.67/1.04, 0.30/0.81
N m; viscous B G^2: 5.8, 9.5, 4.0, 0.41, 0.43, 0.22 N m s/rad. Gravity: 9.81 m/s^2 along -z of the world frame F.

Joint ranges (data for planners; the plant does not enforce them). The Robotics Toolbox for Python 1.5
``Puma560`` (standard DH, Corke's frames) gives, citing Wang and Chen, IEEE T-RA 7(4) 1991: [-160, 160],
[-45, 225], [-225, 45], [-110, 170], [-100, 100], [-266, 266] deg. ``robot_parameters.toml`` lists symmetric
ranges (+-160, +-110, +-135, +-266, +-100, +-266), which are placeholders of an older Toolbox version (the same
file there carries the ranges above as comments) and are in Corke's convention, not the thesis's; they are not
used. In the thesis's convention (map below) the ranges are ``JOINT_RANGES_DEG``: phi1 [-160, 160],
theta2 [-225, 45], theta3 [-45, 225], theta4 [-110, 170], theta5 [-100, 100], theta6 [-86, 446] deg, with F's
x axis chosen so that phi1 = 0 is the middle of joint 1's range. (An elbow-up pose with the camera looking down,
``DOWNWARD_START_Q``, has theta3 near 175 deg and theta5 near 79 deg; the elbow-down solution of the same camera
pose needs theta5 near 160 deg, outside the wrist's range.)
Torque limits: 97.6, 186.4, 89.4, 24.2, 20.1, 21.3 N m at the joints, AKB 1986 Table 7 ("maximum torque") as
quoted in public robotics code (not re-read from the paper here); used as the PID's saturation.

AKB frames and the thesis's frames
----------------------------------
AKB's modified-DH table (``mdl_puma560akb.m``): alpha_(i-1) = (0, -90, 0, 90, -90, 90) deg, a_(i-1) = (0, 0,
0.4318, -0.0203, 0, 0) m, d_i = (0, 0.2435, -0.0934, 0.4331, 0, 0) m. The twist angles and their signs are
the *same* as Table 4-1's (the thesis's signs differ from Craig's textbook table, alpha = (0, -90, 0, -90, 90,
-90) with a3 = +0.0203, not from AKB's), and so are the joint zeros and directions. Hence:

* joint angle map thesis <-> AKB: the identity, ``q_AKB = q_thesis``;
* link frames: same orientation (the fixed rotation between the conventions is the identity for every link);
* link-frame origins: frame 2's origin differs. Axes 2 and 3 are parallel, so the common normal that fixes the
  origin of frame 2 on axis 2 is not unique and the two tables split the shoulder offset differently: AKB put
  it at d2 = 0.2435 m along z2 (and d3 = -0.0934 m back), the thesis at S2 = 0.1505 m (S3 = 0). AKB's frame-2
  origin is therefore at (0, 0, 0.2435 - 0.1505) = (0, 0, +0.093) m in the thesis's frame 2, and link 2's
  centre of mass, given in AKB's frame, is at (0.068, 0.006, -0.016 + 0.093) = (0.068, 0.006, 0.077) m in the
  thesis's frame 2. Every other origin is fixed by the geometry (intersection of axes 1 and 2; the common
  normal of the perpendicular axes 3 and 4; the wrist centre) and is the same physical point in both tables;
* lengths: AKB's d2 + d3 = 0.1501 m against S2 = 0.1505 m, a3 = -0.0203 m against a34 = -0.0191 m (0.4 mm and
  1.2 mm). As ``robot_parameters.toml`` says, the thesis's kinematics are used with AKB's inertial
  parameters; the length differences change the gravity torques by at most 0.015 N m (joints 2 and 3, 0.04 % of
  the 37 N m of joint 2) and the mass matrix by at most 2.1e-3 kg m^2 at the test poses
  (``tests/hw_emulators/test_puma560.py`` compares both against Robotics Toolbox values).

Other tables of the same arm (both tested in ``tests/hw_emulators/test_puma560.py``):

* Craig's textbook (modified DH, alpha = (0, -90, 0, -90, 90, -90) deg, a3 = +0.0203 m, the shoulder
  offset in d3, d4): ``theta_thesis = (theta1, theta2, theta3 + pi, theta4 + pi, -theta5, theta6)_Craig``.
  Frames 1, 4 and 6 are the same frames; Craig's frame 2 has the same axes with its origin at the shoulder,
  S2 back along z2 (Craig puts the shoulder offset in d3); his frame 3 is the thesis's turned by pi about z3
  (hence a3 > 0); his frame 5 is turned by pi about x5, so joint 5 turns the other way.
* Corke's standard-DH ``Puma560`` (Robotics Toolbox; alpha = (90, 0, -90, 90, -90, 0) deg, a2 = 0.4318,
  a3 = 0.0203, d3 = 0.15005, d4 = 0.4318 m, plus a pedestal d1): every joint axis and its positive sense
  coincide under ``theta_thesis = theta_Corke + (0, pi, pi, 0, 0, pi)`` when F is Corke's base frame turned
  by pi about z (``F_FROM_CORKE_BASE``); the joint-6 frames then coincide and the wrist centres agree to the
  length differences (about 2 mm).

Algorithms and cost
-------------------
* Inverse dynamics: recursive Newton-Euler in the link frames (Craig's outward/inward iterations, moments
  about the link-frame origins).
* Forward dynamics: composite-rigid-body algorithm (CRBA) for the mass matrix, one Newton-Euler pass with
  qdd = 0 for the bias (Coriolis, centrifugal, gravity), friction, and a hand-written 6x6 Cholesky solve,
  sharing the joint sines and cosines. CRBA was chosen over the articulated-body algorithm (ABA, O(n)) because
  at n = 6 the O(n^2) part is small (15 column propagations of 3-vectors), CRBA works with 3x3 inertias and
  3-vectors where ABA needs 6x6 articulated inertias per link, and CRBA yields M, which the kinetic energy,
  ``mass_matrix`` and the plant's implicit friction (M + dt D) need anyway.
* Integrator of ``Puma560Plant`` (leapfrog with a predicted mid-step velocity, one forward-dynamics call per
  tick): see its docstring.

Everything called per tick is a kernel (``compiled.kernel``): scalar code on floats, compiled by numba in
nopython mode (cached on disk; ``load_kernels`` loads them before a loop starts), with the Python original as
``py_func`` (the tests run both and compare); a compiled call costs a few microseconds, about a tenth of the
Python original (``benchmarks/bench_puma.py`` times them). The public kinematics functions take and return
numpy arrays. The
kinematics functions always use Table 4-1; ``Puma560Parameters``' lengths only enter the dynamics. Pure module:
no I/O, no clock, no threads.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from hw_emulators.models.compiled import kernel as _kernel

Vec3 = tuple[float, float, float]
Vec6 = tuple[float, float, float, float, float, float]

# --------------------------------------------------------------------------------------------------------------
# Published numbers
# --------------------------------------------------------------------------------------------------------------

#: Table 4-1 (Jang 2012), metres and degrees; index j-1 for joint j. Joint 1 is F_1T = Rz(phi1).
THESIS_LINK_LENGTH_M: Vec6 = (0.0, 0.0, 0.4318, -0.0191, 0.0, 0.0)  # a_(j-1)j
THESIS_TWIST_DEG: Vec6 = (0.0, -90.0, 0.0, 90.0, -90.0, 90.0)  # alpha_(j-1)j
THESIS_JOINT_OFFSET_M: Vec6 = (0.0, 0.1505, 0.0, 0.4331, 0.0, 0.0)  # S_j (S6 = 0: camera offset in the tool)

#: AKB 1986 modified-DH table as in the Robotics Toolbox for MATLAB mdl_puma560akb.m (for the frame mapping).
AKB_LINK_LENGTH_M: Vec6 = (0.0, 0.0, 0.4318, -0.0203, 0.0, 0.0)
AKB_TWIST_DEG: Vec6 = (0.0, -90.0, 0.0, 90.0, -90.0, 90.0)
AKB_JOINT_OFFSET_M: Vec6 = (0.0, 0.2435, -0.0934, 0.4331, 0.0, 0.0)

#: Origin of AKB's link frame i expressed in the thesis's link frame i (the rotation between them is identity).
#: Only frame 2 differs: the shoulder offset along the parallel axes 2 and 3 is split differently (see the
#: module docstring).
AKB_FRAME_ORIGIN_IN_THESIS_FRAME_M: tuple[Vec3, ...] = (
    (0.0, 0.0, 0.0),
    (0.0, 0.0, AKB_JOINT_OFFSET_M[1] - THESIS_JOINT_OFFSET_M[1]),
    (0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0),
)

AKB_MASS_KG: Vec6 = (0.0, 17.4, 4.8, 0.82, 0.34, 0.09)
AKB_COM_M: tuple[Vec3, ...] = (
    (0.0, 0.0, 0.0), (0.068, 0.006, -0.016), (0.0, -0.070, 0.014),
    (0.0, 0.0, -0.019), (0.0, 0.0, 0.0), (0.0, 0.0, 0.032),
)
#: About the centre of mass, in the link frame's axes: (Ixx, Iyy, Izz, Ixy, Iyz, Ixz), kg m^2.
AKB_INERTIA_KG_M2: tuple[Vec6, ...] = (
    (0.0, 0.0, 0.35, 0.0, 0.0, 0.0),
    (0.13, 0.524, 0.539, 0.0, 0.0, 0.0),
    (0.066, 0.0125, 0.066, 0.0, 0.0, 0.0),
    (1.8e-3, 1.8e-3, 1.3e-3, 0.0, 0.0, 0.0),
    (0.3e-3, 0.3e-3, 0.4e-3, 0.0, 0.0, 0.0),
    (0.15e-3, 0.15e-3, 0.04e-3, 0.0, 0.0, 0.0),
)
AKB_MOTOR_INERTIA_KG_M2: Vec6 = (291e-6, 409e-6, 299e-6, 35e-6, 35e-6, 35e-6)
AKB_GEAR_RATIO: Vec6 = (-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686)

#: Corke and Armstrong-Helouvry 1994, motor referenced.
CORKE_VISCOUS_NMS_PER_RAD: Vec6 = (1.48e-3, 0.817e-3, 1.38e-3, 71.2e-6, 82.6e-6, 36.7e-6)
CORKE_COULOMB_POSITIVE_NM: Vec6 = (0.395, 0.126, 0.132, 11.2e-3, 9.26e-3, 3.96e-3)
CORKE_COULOMB_NEGATIVE_NM: Vec6 = (-0.435, -0.071, -0.105, -16.9e-3, -14.5e-3, -10.5e-3)

#: Joint ranges of Corke's standard-DH Puma560 (Robotics Toolbox for Python 1.5, citing Wang and Chen 1991), deg.
CORKE_JOINT_RANGES_DEG: tuple[tuple[float, float], ...] = (
    (-160.0, 160.0), (-45.0, 225.0), (-225.0, 45.0), (-110.0, 170.0), (-100.0, 100.0), (-266.0, 266.0),
)
#: theta_thesis = theta_Corke + this (radians), F being Corke's base frame turned by pi about z.
THESIS_FROM_CORKE_OFFSET_RAD: Vec6 = (0.0, math.pi, math.pi, 0.0, 0.0, math.pi)
#: Rotation F <- Corke's base frame (pedestal height aside).
F_FROM_CORKE_BASE: tuple[Vec3, ...] = ((-1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0))
#: The same ranges in the thesis's convention (module docstring), degrees.
JOINT_RANGES_DEG: tuple[tuple[float, float], ...] = tuple(
    (lo + math.degrees(o), hi + math.degrees(o)) if i != 1 else (lo + math.degrees(o) - 360.0,
                                                                  hi + math.degrees(o) - 360.0)
    for i, ((lo, hi), o) in enumerate(zip(CORKE_JOINT_RANGES_DEG, THESIS_FROM_CORKE_OFFSET_RAD, strict=True))
)
#: robot_parameters.toml's symmetric ranges (Corke's convention, placeholders of an older Toolbox): not used.
TOML_JOINT_LIMITS_DEG: tuple[tuple[float, float], ...] = (
    (-160.0, 160.0), (-110.0, 110.0), (-135.0, 135.0), (-266.0, 266.0), (-100.0, 100.0), (-266.0, 266.0),
)
#: AKB 1986 Table 7 "maximum torque" (as quoted in public robotics code), N m at the joint.
AKB_MAX_JOINT_TORQUE_NM: Vec6 = (97.6, 186.4, 89.4, 24.2, 20.1, 21.3)

GRAVITY_M_S2 = 9.81


def akb_com_in_thesis_frames() -> tuple[Vec3, ...]:
    """Centres of mass of AKB's table moved into the thesis's link frames (identity rotation, frame-2 shift)."""
    return tuple(
        (c[0] + o[0], c[1] + o[1], c[2] + o[2])
        for c, o in zip(AKB_COM_M, AKB_FRAME_ORIGIN_IN_THESIS_FRAME_M, strict=True)
    )


def _six(name: str, value: Sequence[float]) -> Vec6:
    values = tuple(float(v) for v in value)
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{name} must be 6 finite numbers, got {value!r}")
    return values  # type: ignore[return-value]


@dataclass(frozen=True)
class Puma560Parameters:
    """All numbers of the model; defaults are the published ones of the module docstring (SI units).

    ``com_m`` is in the *thesis's* link frames (``akb_com_in_thesis_frames()``); ``inertia_kg_m2`` is about the
    centre of mass, (Ixx, Iyy, Izz, Ixy, Iyz, Ixz). ``include_friction`` and ``include_motor_inertia`` switch
    those terms in every dynamics method and in the plant.
    """

    link_length_m: Vec6 = THESIS_LINK_LENGTH_M
    twist_deg: Vec6 = THESIS_TWIST_DEG
    joint_offset_m: Vec6 = THESIS_JOINT_OFFSET_M
    mass_kg: Vec6 = AKB_MASS_KG
    com_m: tuple[Vec3, ...] = field(default_factory=akb_com_in_thesis_frames)
    inertia_kg_m2: tuple[Vec6, ...] = AKB_INERTIA_KG_M2
    motor_inertia_kg_m2: Vec6 = AKB_MOTOR_INERTIA_KG_M2
    gear_ratio: Vec6 = AKB_GEAR_RATIO
    viscous_motor_nms_per_rad: Vec6 = CORKE_VISCOUS_NMS_PER_RAD
    coulomb_positive_motor_nm: Vec6 = CORKE_COULOMB_POSITIVE_NM
    coulomb_negative_motor_nm: Vec6 = CORKE_COULOMB_NEGATIVE_NM
    coulomb_velocity_width_rad_s: float = 0.01
    gravity_m_s2: float = GRAVITY_M_S2
    include_friction: bool = True
    include_motor_inertia: bool = True
    joint_ranges_deg: tuple[tuple[float, float], ...] = JOINT_RANGES_DEG
    torque_limit_nm: Vec6 = AKB_MAX_JOINT_TORQUE_NM

    def __post_init__(self) -> None:
        for name in ("link_length_m", "twist_deg", "joint_offset_m", "mass_kg", "motor_inertia_kg_m2",
                     "gear_ratio", "viscous_motor_nms_per_rad", "coulomb_positive_motor_nm",
                     "coulomb_negative_motor_nm", "torque_limit_nm"):
            object.__setattr__(self, name, _six(name, getattr(self, name)))
        if len(self.com_m) != 6 or len(self.inertia_kg_m2) != 6:
            raise ValueError("com_m and inertia_kg_m2 need one entry per link (6)")
        object.__setattr__(self, "com_m", tuple(tuple(float(x) for x in c) for c in self.com_m))
        object.__setattr__(self, "inertia_kg_m2", tuple(_six("inertia", i) for i in self.inertia_kg_m2))
        if any(len(c) != 3 for c in self.com_m):
            raise ValueError("each com_m entry must be (x, y, z)")
        if any(m < 0.0 for m in self.mass_kg):
            raise ValueError(f"mass_kg must be non-negative, got {self.mass_kg}")
        if not self.coulomb_velocity_width_rad_s > 0.0:
            raise ValueError("coulomb_velocity_width_rad_s must be > 0")
        if any(g == 0.0 for g in self.gear_ratio):
            raise ValueError("gear_ratio entries must be non-zero")


# --------------------------------------------------------------------------------------------------------------
# Kinematics (plain floats inside, numpy at the public surface)
# --------------------------------------------------------------------------------------------------------------

Frame = tuple[tuple[float, ...], Vec3]  # (row-major 3x3 rotation as 9 floats, origin)


def _chain_constants(link_length: Sequence[float], twist_deg: Sequence[float],
                     joint_offset: Sequence[float]) -> np.ndarray:
    """Per joint (cos alpha, sin alpha, a, px, py, pz) with p the frame origin in the parent frame (Eq. 4-2),
    shape (6, 6)."""
    out = []
    for a, alpha_deg, s in zip(link_length, twist_deg, joint_offset, strict=True):
        alpha = math.radians(alpha_deg)
        ca, sa = math.cos(alpha), math.sin(alpha)
        # Exact zeros/ones for the right angles of Table 4-1, so no 6e-17 residue leaks into the frames.
        ca, sa = (round(ca) if abs(ca - round(ca)) < 1e-12 else ca), (round(sa) if abs(sa - round(sa)) < 1e-12
                                                                      else sa)
        out.append((float(ca), float(sa), float(a), float(a), float(-sa * s), float(ca * s)))
    return np.array(out)


THESIS_CHAIN = _chain_constants(THESIS_LINK_LENGTH_M, THESIS_TWIST_DEG, THESIS_JOINT_OFFSET_M)


@_kernel
def _frames_kernel(q, chain):
    """World frames F_iT, i = 1..6 (Eqs. 4-1, 4-2): row i is (R row-major 9, origin 3), shape (6, 12)."""
    out = np.empty((6, 12))
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px = py = pz = 0.0
    for i in range(6):
        ca, sa, ox, oy, oz = chain[i, 0], chain[i, 1], chain[i, 3], chain[i, 4], chain[i, 5]
        # origin: p += R o
        px, py, pz = (px + r00 * ox + r01 * oy + r02 * oz, py + r10 * ox + r11 * oy + r12 * oz,
                      pz + r20 * ox + r21 * oy + r22 * oz)
        # R = R Rx(alpha): columns 1, 2 mix
        r01, r02 = r01 * ca + r02 * sa, -r01 * sa + r02 * ca
        r11, r12 = r11 * ca + r12 * sa, -r11 * sa + r12 * ca
        r21, r22 = r21 * ca + r22 * sa, -r21 * sa + r22 * ca
        # R = R Rz(theta): columns 0, 1 mix
        c, s = math.cos(q[i]), math.sin(q[i])
        r00, r01 = r00 * c + r01 * s, -r00 * s + r01 * c
        r10, r11 = r10 * c + r11 * s, -r10 * s + r11 * c
        r20, r21 = r20 * c + r21 * s, -r20 * s + r21 * c
        row = out[i]
        row[0], row[1], row[2], row[3], row[4], row[5], row[6], row[7], row[8] = \
            r00, r01, r02, r10, r11, r12, r20, r21, r22
        row[9], row[10], row[11] = px, py, pz
    return out


def _frames_floats(q: Sequence[float], chain: np.ndarray = THESIS_CHAIN) -> list[Frame]:
    """World frames F_iT, i = 1..6, as (R row-major 9-tuple, origin) in plain floats (Eqs. 4-1, 4-2)."""
    return [(tuple(row[:9]), tuple(row[9:])) for row in _frames_kernel(_floats(q), chain).tolist()]


def _floats(v: Sequence[float]) -> tuple[float, ...]:
    """A kernel's state argument: a tuple of floats (one compiled signature; a list would be a second, slower
    one, and ints a third)."""
    return v if type(v) is tuple and type(v[0]) is float else tuple(float(x) for x in v)


def _as_q(q: Sequence[float] | np.ndarray) -> tuple[float, ...]:
    values = tuple(float(v) for v in np.asarray(q, dtype=float).reshape(-1))
    if len(values) != 6:
        raise ValueError(f"q must have 6 joint values, got {len(values)}")
    return values


def _homogeneous(frame: Frame) -> np.ndarray:
    r, p = frame
    return np.array([[r[0], r[1], r[2], p[0]], [r[3], r[4], r[5], p[1]], [r[6], r[7], r[8], p[2]],
                     [0.0, 0.0, 0.0, 1.0]])


def joint_frames(q: Sequence[float] | np.ndarray) -> np.ndarray:
    """F_iT for i = 1..6 (Eqs. 4-1, 4-2), shape (6, 4, 4); world F <- joint frame i."""
    return np.stack([_homogeneous(f) for f in _frames_floats(_as_q(q))])


def forward_kinematics(q: Sequence[float] | np.ndarray) -> np.ndarray:
    """F_6T (Eq. 4-1), shape (4, 4): world F <- joint-6 frame (the camera/tool is not included)."""
    return _homogeneous(_frames_floats(_as_q(q))[-1])


def _jacobian_floats(frames: list[Frame]) -> list[list[float]]:
    """Eq. 4-4: 6x6 as rows; column i = [S_i x (P6 - P_i); S_i] in the world frame."""
    p6 = frames[-1][1]
    cols = []
    for r, p in frames:
        sx, sy, sz = r[2], r[5], r[8]
        dx, dy, dz = p6[0] - p[0], p6[1] - p[1], p6[2] - p[2]
        cols.append((sy * dz - sz * dy, sz * dx - sx * dz, sx * dy - sy * dx, sx, sy, sz))
    return [[cols[j][i] for j in range(6)] for i in range(6)]


def jacobian(q: Sequence[float] | np.ndarray) -> np.ndarray:
    """Eq. 4-4 Jacobian (6, 6): rows 0-2 the linear velocity of the joint-6 origin, rows 3-5 the angular velocity,
    both in the world frame F. Column i is [S_i x (P_6 - P_i); S_i], S_i the third column of F_iT's rotation."""
    return np.array(_jacobian_floats(_frames_floats(_as_q(q))))


# --------------------------------------------------------------------------------------------------------------
# Camera (tool) transform and velocities (Eqs. 4-3, 4-5, 4-6)
# --------------------------------------------------------------------------------------------------------------


def _rpy_matrix(roll: float, pitch: float, yaw: float) -> tuple[float, ...]:
    """Rz(yaw) Ry(pitch) Rx(roll), row-major."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), \
        math.sin(yaw)
    return (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
            sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
            -sp, cp * sr, cp * cr)


@dataclass(frozen=True)
class ToolTransform:
    """Joint-6 frame -> camera frame C (Fig. 4-1, Assumption 4; Eq. 4-3's 6P_tool).

    The projection centre is at ``s6_m`` along joint axis 6 (the optical axis, camera z) and ``a67_m`` along
    joint frame 6's x axis (the image x axis). ``mount_rotation_rpy_rad`` (roll about x, pitch about y, yaw
    about z, composed Rz Ry Rx) and ``mount_offset_m`` are a small mount error applied in the nominal camera
    frame: 6_CT = Trans(a67, 0, s6) [R_rpy, offset]. Metres and radians.
    """

    s6_m: float
    a67_m: float
    mount_rotation_rpy_rad: Vec3 = (0.0, 0.0, 0.0)
    mount_offset_m: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("s6_m", "a67_m"):
            if not math.isfinite(float(getattr(self, name))):
                raise ValueError(f"ToolTransform.{name} must be finite")
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("mount_rotation_rpy_rad", "mount_offset_m"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"ToolTransform.{name} must be 3 finite numbers")
            object.__setattr__(self, name, v)
        o = self.mount_offset_m
        # cached for the per-tick path (not dataclass fields: equality and hashing use the four fields only)
        object.__setattr__(self, "_rotation", _rpy_matrix(*self.mount_rotation_rpy_rad))
        object.__setattr__(self, "_offset", (self.a67_m + o[0], o[1], self.s6_m + o[2]))
        object.__setattr__(self, "_mount", np.array(self._rotation + self._offset))  # the kernels' (12,) form

    @property
    def mount(self) -> np.ndarray:
        """The mount as the kernels take it: rotation 6_C R (row-major, 9) then the projection centre (3)."""
        return self._mount  # type: ignore[attr-defined]

    def rotation_floats(self) -> tuple[float, ...]:
        """Rotation 6_C R (row-major 9-tuple)."""
        return self._rotation  # type: ignore[attr-defined]

    def offset_floats(self) -> Vec3:
        """Projection centre in joint frame 6 (metres)."""
        return self._offset  # type: ignore[attr-defined]

    def matrix(self) -> np.ndarray:
        """6_CT, shape (4, 4)."""
        return _homogeneous((self.rotation_floats(), self.offset_floats()))


#: Default camera mount of the emulated lab (not in the thesis; see the module docstring).
DEFAULT_TOOL = ToolTransform(s6_m=0.15, a67_m=0.05)


@_kernel
def _tool_pose_kernel(f6, mount):
    """Camera pose from frame 6 (a row of ``_frames_kernel``) and the mount (rotation 9, offset 3): (R_FC
    row-major 9-tuple, projection centre)."""
    m0, m1, m2, m3, m4, m5, m6, m7, m8, o0, o1, o2 = (mount[0], mount[1], mount[2], mount[3], mount[4], mount[5],
                                                      mount[6], mount[7], mount[8], mount[9], mount[10], mount[11])
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = f6[0], f6[1], f6[2], f6[3], f6[4], f6[5], f6[6], f6[7], f6[8]
    rc = (r0 * m0 + r1 * m3 + r2 * m6, r0 * m1 + r1 * m4 + r2 * m7, r0 * m2 + r1 * m5 + r2 * m8,
          r3 * m0 + r4 * m3 + r5 * m6, r3 * m1 + r4 * m4 + r5 * m7, r3 * m2 + r4 * m5 + r5 * m8,
          r6 * m0 + r7 * m3 + r8 * m6, r6 * m1 + r7 * m4 + r8 * m7, r6 * m2 + r7 * m5 + r8 * m8)
    pc = (f6[9] + r0 * o0 + r1 * o1 + r2 * o2, f6[10] + r3 * o0 + r4 * o1 + r5 * o2,
          f6[11] + r6 * o0 + r7 * o1 + r8 * o2)
    return rc, pc


def _tool_pose_floats(frame6: Frame, tool: ToolTransform) -> Frame:
    return _tool_pose_kernel(np.array(frame6[0] + frame6[1]), tool.mount)


def tool_pose(q: Sequence[float] | np.ndarray, tool: ToolTransform = DEFAULT_TOOL) -> np.ndarray:
    """World F <- camera frame C, shape (4, 4) (Eq. 4-3 extended by the camera's rotation)."""
    return _homogeneous(camera_pose_floats(_as_q(q), tool))


@_kernel
def _camera_pose_kernel(q, chain, mount):
    return _tool_pose_kernel(_frames_kernel(q, chain)[5], mount)


def camera_pose_floats(q: Sequence[float], tool: ToolTransform = DEFAULT_TOOL) -> Frame:
    """(R_FC row-major, r_cam) only: forward kinematics and the tool, without the Jacobian (about half the cost
    of ``camera_state_floats``), for the per-tick pose streams."""
    return _camera_pose_kernel(_floats(q), THESIS_CHAIN, tool.mount)


@_kernel
def _rotation_quaternion_kernel(r):
    """(w, x, y, z) of a row-major rotation 9-tuple (Shepperd's method: the largest of w, x, y, z first)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8]
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        return (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    if m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        return ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    if m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        return ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
    return ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)


@_kernel
def camera_position_quaternion_kernel(q, chain, mount):
    rc, pc = _tool_pose_kernel(_frames_kernel(q, chain)[5], mount)
    return pc, _rotation_quaternion_kernel(rc)


def camera_position_quaternion(q: Sequence[float], tool: ToolTransform = DEFAULT_TOOL
                               ) -> tuple[Vec3, tuple[float, float, float, float]]:
    """(r_cam, orientation quaternion (w, x, y, z) of R_FC) in one kernel: what the per-tick pose streams carry."""
    return camera_position_quaternion_kernel(_floats(q), THESIS_CHAIN, tool.mount)


@_kernel
def _camera_state_kernel(q, qd, chain, mount):
    frames = _frames_kernel(q, chain)
    p6x, p6y, p6z = frames[5, 9], frames[5, 10], frames[5, 11]
    v6x = v6y = v6z = wx = wy = wz = 0.0
    for i in range(6):  # Eq. 4-4 without building J
        r, rate = frames[i], qd[i]
        sx, sy, sz = r[2] * rate, r[5] * rate, r[8] * rate
        dx, dy, dz = p6x - r[9], p6y - r[10], p6z - r[11]
        v6x += sy * dz - sz * dy
        v6y += sz * dx - sx * dz
        v6z += sx * dy - sy * dx
        wx += sx
        wy += sy
        wz += sz
    rc, pc = _tool_pose_kernel(frames[5], mount)
    dx, dy, dz = pc[0] - p6x, pc[1] - p6y, pc[2] - p6z
    vx, vy, vz = v6x + wy * dz - wz * dy, v6y + wz * dx - wx * dz, v6z + wx * dy - wy * dx
    v_c = (rc[0] * vx + rc[3] * vy + rc[6] * vz, rc[1] * vx + rc[4] * vy + rc[7] * vz,
           rc[2] * vx + rc[5] * vy + rc[8] * vz)
    w_c = (rc[0] * wx + rc[3] * wy + rc[6] * wz, rc[1] * wx + rc[4] * wy + rc[7] * wz,
           rc[2] * wx + rc[5] * wy + rc[8] * wz)
    return rc, pc, (vx, vy, vz), (wx, wy, wz), v_c, w_c


def camera_state_floats(q: Sequence[float], qd: Sequence[float], tool: ToolTransform = DEFAULT_TOOL
                        ) -> tuple[tuple[float, ...], Vec3, Vec3, Vec3, Vec3, Vec3]:
    """Per-tick helper in plain floats: (R_FC row-major, r_cam, v_tool_world, omega_world, v_c, omega_c).

    v_tool_world and omega_world are Eq. 4-5 (velocity of the projection centre and angular velocity, world
    frame); v_c, omega_c are the same expressed in the camera frame (R^T v, R^T omega), what the thesis's PUMA
    workstation sent over serial.
    """
    return _camera_state_kernel(_floats(q), _floats(qd), THESIS_CHAIN, tool.mount)


@_kernel
def _joint_rate_kernel(q, u, chain, mount, min_manipulability):
    """Eq. 4-6 for a camera-frame twist u = (v_c, omega): qd = J^-1 [R v_c - (R omega) x (P_tool - P_6); R omega]
    and |det J| (the manipulability); qd is NaN where |det J| < ``min_manipulability`` (the caller damps)."""
    frames = _frames_kernel(q, chain)
    jac = np.empty((6, 6))
    p6x, p6y, p6z = frames[5, 9], frames[5, 10], frames[5, 11]
    for i in range(6):  # Eq. 4-4, column i = [S_i x (P6 - P_i); S_i]
        r = frames[i]
        sx, sy, sz = r[2], r[5], r[8]
        dx, dy, dz = p6x - r[9], p6y - r[10], p6z - r[11]
        jac[0, i], jac[1, i], jac[2, i] = sy * dz - sz * dy, sz * dx - sx * dz, sx * dy - sy * dx
        jac[3, i], jac[4, i], jac[5, i] = sx, sy, sz
    r, pc = _tool_pose_kernel(frames[5], mount)
    vx, vy, vz, wx, wy, wz = u[0], u[1], u[2], u[3], u[4], u[5]
    v0, v1, v2 = r[0] * vx + r[1] * vy + r[2] * vz, r[3] * vx + r[4] * vy + r[5] * vz, r[6] * vx + r[7] * vy + r[8] * vz
    w0, w1, w2 = r[0] * wx + r[1] * wy + r[2] * wz, r[3] * wx + r[4] * wy + r[5] * wz, r[6] * wx + r[7] * wy + r[8] * wz
    ax, ay, az = pc[0] - p6x, pc[1] - p6y, pc[2] - p6z
    rhs = np.array([v0 - (w1 * az - w2 * ay), v1 - (w2 * ax - w0 * az), v2 - (w0 * ay - w1 * ax), w0, w1, w2])
    manip = abs(np.linalg.det(jac))
    if manip < min_manipulability:
        return np.full(6, np.nan), manip
    return np.linalg.solve(jac, rhs), manip


def tool_twist(q: Sequence[float] | np.ndarray, qd: Sequence[float] | np.ndarray,
               tool: ToolTransform = DEFAULT_TOOL) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 4-5: (velocity of the camera's projection centre, angular velocity), both in the world frame F."""
    _, _, v, w, _, _ = camera_state_floats(_as_q(q), _as_q(qd), tool)
    return np.array(v), np.array(w)


def camera_twist_in_camera_frame(q: Sequence[float] | np.ndarray, qd: Sequence[float] | np.ndarray,
                                 tool: ToolTransform = DEFAULT_TOOL) -> tuple[np.ndarray, np.ndarray]:
    """(v_c, omega): the camera's linear velocity (projection centre) and angular velocity relative to the world,
    expressed in the camera frame (R^T v, R^T omega) -- the velocities of the thesis's Eq. 2-12 and serial link."""
    _, _, _, _, vc, wc = camera_state_floats(_as_q(q), _as_q(qd), tool)
    return np.array(vc), np.array(wc)


@dataclass(frozen=True)
class InverseVelocityResult:
    """Diagnostics of ``inverse_velocity``: manipulability sqrt(det(J J^T)) (= |det J|), whether damped least
    squares was used, and the damping factor lambda (same units as J's entries; 0 when not damped)."""

    manipulability: float
    damped: bool
    damping: float


#: Below this manipulability ``inverse_velocity`` switches to damped least squares. At the downward-looking
#: start pose it is 0.100; it goes to 0 at the wrist (theta5 = 0), elbow and shoulder singularities (near the
#: start pose it reaches this value at theta5 = 1.1 deg).
DEFAULT_MIN_MANIPULABILITY = 2e-3
#: Largest damping factor lambda (reached at manipulability 0): qd = J^T (J J^T + lambda^2 I)^-1 x.
DEFAULT_MAX_DAMPING = 0.05


def inverse_velocity(q: Sequence[float] | np.ndarray, v_tool_world: Sequence[float] | np.ndarray,
                     omega_world: Sequence[float] | np.ndarray, tool: ToolTransform = DEFAULT_TOOL,
                     min_manipulability: float = DEFAULT_MIN_MANIPULABILITY,
                     max_damping: float = DEFAULT_MAX_DAMPING) -> tuple[np.ndarray, InverseVelocityResult]:
    """Eq. 4-6: joint velocities for a requested camera twist (world frame).

    v_6 = v_tool - omega x (P_tool - P_6), qd = J^-1 [v_6; omega]. When the manipulability w = sqrt(det(J J^T))
    is below ``min_manipulability`` (w0), damped least squares is used instead (Nakamura and Hanafusa 1986):
    qd = J^T (J J^T + lambda^2 I)^-1 [v_6; omega] with lambda^2 = max_damping^2 (1 - (w / w0)^2), which is
    continuous at w = w0 and bounded at the singularity.
    """
    qv = _as_q(q)
    frames = _frames_floats(qv)
    jac = np.array(_jacobian_floats(frames))
    v = np.asarray(v_tool_world, dtype=float).reshape(3)
    w = np.asarray(omega_world, dtype=float).reshape(3)
    _, pc = _tool_pose_floats(frames[-1], tool)
    arm = np.array(pc) - np.array(frames[-1][1])
    x = np.concatenate([v - np.cross(w, arm), w])
    manip = float(math.sqrt(max(np.linalg.det(jac @ jac.T), 0.0)))
    if manip >= min_manipulability:
        return np.linalg.solve(jac, x), InverseVelocityResult(manip, False, 0.0)
    lam2 = max_damping ** 2 * (1.0 - (manip / min_manipulability) ** 2)
    qd = jac.T @ np.linalg.solve(jac @ jac.T + lam2 * np.eye(6), x)
    return qd, InverseVelocityResult(manip, True, math.sqrt(lam2))


def joint_rate_for_camera_twist(q: Sequence[float] | np.ndarray, u: Sequence[float] | np.ndarray,
                                tool: ToolTransform = DEFAULT_TOOL) -> tuple[np.ndarray, float]:
    """Eq. 4-6 for a camera-frame twist u = (v_c, omega): qd = J^-1 [R v_c - (R omega) x (P_tool - P_6); R omega]
    and the manipulability |det J|. One compiled kernel (a plan makes some 10 000 of these calls); below
    ``DEFAULT_MIN_MANIPULABILITY`` it is ``inverse_velocity``'s damped least squares."""
    qv, uv = np.asarray(q, dtype=float).reshape(6), np.asarray(u, dtype=float).reshape(6)
    qd, manip = _joint_rate_kernel(qv, uv, THESIS_CHAIN, tool.mount,
                                   DEFAULT_MIN_MANIPULABILITY)
    if manip >= DEFAULT_MIN_MANIPULABILITY:
        return qd, manip
    r = np.array(camera_pose_floats(tuple(qv.tolist()), tool)[0]).reshape(3, 3)
    qd, result = inverse_velocity(qv, r @ uv[:3], r @ uv[3:], tool)
    return np.asarray(qd, dtype=float), result.manipulability


def manipulability(q: Sequence[float] | np.ndarray) -> float:
    """sqrt(det(J J^T)) of the Eq. 4-4 Jacobian."""
    jac = jacobian(q)
    return float(math.sqrt(max(np.linalg.det(jac @ jac.T), 0.0)))


# --------------------------------------------------------------------------------------------------------------
# Dynamics
# --------------------------------------------------------------------------------------------------------------


class Puma560Dynamics:
    """Rigid-body dynamics of the PUMA 560 with the thesis's kinematics and AKB's inertial parameters.

    ``inverse_dynamics(q, qd, qdd) = M(q) qdd + c(q, qd) + g(q) + friction(qd)``, M including the reflected motor
    inertia G^2 Jm when ``include_motor_inertia``; friction is the torque the drives need to overcome it (same
    sign as qd; the Robotics Toolbox's ``friction`` returns the opposite sign), zero unless
    ``include_friction``. Built once; the ``*_floats`` methods are the plain-float per-tick paths, the others
    take and return numpy arrays.
    """

    def __init__(self, params: Puma560Parameters | None = None) -> None:
        self.params = p = params if params is not None else Puma560Parameters()
        self._chain = _chain_constants(p.link_length_m, p.twist_deg, p.joint_offset_m)
        links = []
        for i in range(6):
            ca, sa, _a, px, py, pz = self._chain[i].tolist()
            m = p.mass_kg[i]
            rx, ry, rz = p.com_m[i]
            ixx, iyy, izz, ixy, iyz, ixz = p.inertia_kg_m2[i]
            # inertia about the link-frame origin (parallel axis): I_o = I_c + m (|r|^2 1 - r r^T)
            oxx = ixx + m * (ry * ry + rz * rz)
            oyy = iyy + m * (rx * rx + rz * rz)
            ozz = izz + m * (rx * rx + ry * ry)
            oxy = ixy - m * rx * ry
            oyz = iyz - m * ry * rz
            oxz = ixz - m * rx * rz
            links.append((ca, sa, px, py, pz, m, m * rx, m * ry, m * rz, oxx, oyy, ozz, oxy, oyz, oxz))
        g = p.gravity_m_s2
        self._g = g
        motor = tuple(gr * gr * jm for gr, jm in zip(p.gear_ratio, p.motor_inertia_kg_m2, strict=True))
        self._motor = motor if p.include_motor_inertia else (0.0,) * 6
        self._friction_on = p.include_friction
        self._viscous = tuple(b * gr * gr for b, gr in zip(p.viscous_motor_nms_per_rad, p.gear_ratio, strict=True))
        # Coulomb magnitude at the joint for qd > 0 and for qd < 0 (motor turns with sign(G qd)).
        pos, neg = [], []
        for gr, tp, tn in zip(p.gear_ratio, p.coulomb_positive_motor_nm, p.coulomb_negative_motor_nm, strict=True):
            mag_motor_pos, mag_motor_neg = abs(tp), abs(tn)
            if gr > 0:
                pos.append(abs(gr) * mag_motor_pos)
                neg.append(abs(gr) * mag_motor_neg)
            else:
                pos.append(abs(gr) * mag_motor_neg)
                neg.append(abs(gr) * mag_motor_pos)
        self._coulomb_pos = tuple(pos)
        self._coulomb_neg = tuple(neg)
        self._inv_width = 1.0 / p.coulomb_velocity_width_rad_s
        # the kernels' form: one row per link, the 15 link constants then motor inertia, viscous and Coulomb terms
        self._model = np.array([(*links[i], self._motor[i], self._viscous[i], pos[i], neg[i]) for i in range(6)])
        self._model.setflags(write=False)

    @property
    def kernel_constants(self) -> tuple[np.ndarray, float]:
        """(model, gravity): what the dynamics kernels take (``gravity_kernel``, ``plant_step_kernel``): one row per
        link, its 15 constants then motor inertia, viscous and Coulomb terms; g (m/s^2)."""
        return self._model, self._g

    # ---------------------------------------------------------------- plain-float paths (kernels below)

    def friction_floats(self, qd: Sequence[float]) -> list[float]:
        """Joint friction torque the drives must overcome (same sign as qd), plain floats; zeros if off."""
        if not self._friction_on:
            return [0.0] * 6
        return _friction_kernel(self._model, self._inv_width, _floats(qd))[0].tolist()

    def gravity_floats(self, q: Sequence[float]) -> tuple[float, ...]:
        """g(q): joint torques that hold the arm still against gravity (N m), plain floats (``gravity_kernel``)."""
        return gravity_kernel(self._model, self._g, _floats(q))

    def mass_matrix_floats(self, q: Sequence[float]) -> list[list[float]]:
        c, s = _cos_sin(_floats(q))
        mm = _crba_kernel(self._model, c, s)
        mm[np.diag_indices(6)] += self._model[:, _MOTOR]
        return mm.tolist()

    def forward_dynamics_floats(self, q: Sequence[float], qd: Sequence[float], tau: Sequence[float],
                                implicit_dt: float = 0.0, velocity_step: Sequence[float] | None = None
                                ) -> list[float]:
        """qdd from M qdd = tau - c - g - friction, plain floats (CRBA + one RNE + Cholesky).

        With ``implicit_dt`` = h > 0 the friction is taken linearly implicitly (backward Euler on the friction
        alone): (M + h D) qdd = tau - c - g - F(qd) + D delta, D = dF/dqd, where ``velocity_step`` delta
        (default 0) is the part of the velocity change over the step that is already known (used by the plant).
        """
        known = _ZERO6 if velocity_step is None else _floats(velocity_step)
        return _forward_dynamics_kernel(self._model, self._g, self._inv_width, self._friction_on, _floats(q),
                                        _floats(qd), _floats(tau), float(implicit_dt), known).tolist()

    def _rne(self, q: Sequence[float], qd: Sequence[float], qdd: Sequence[float] | None, gravity: float
             ) -> list[float]:
        c, s = _cos_sin(_floats(q))
        return _rne_kernel(self._model, c, s, _floats(qd), _ZERO6 if qdd is None else _floats(qdd),
                           float(gravity)).tolist()

    # ---------------------------------------------------------------- numpy API

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """tau = M(q) qdd + c(q, qd) + g(q) + friction(qd) (N m), with motor inertia and friction if enabled."""
        qv, qdv, qddv = _as_q(q), _as_q(qd), _as_q(qdd)
        tau = self._rne(qv, qdv, qddv, self._g)
        fr = self.friction_floats(qdv)
        return np.array([tau[i] + self._motor[i] * qddv[i] + fr[i] for i in range(6)])

    def gravity(self, q) -> np.ndarray:
        """g(q) (N m): the joint torques that hold the arm still."""
        return np.array(self.gravity_floats(_as_q(q)))

    def mass_matrix(self, q) -> np.ndarray:
        """M(q) (6, 6), kg m^2, including G^2 Jm on the diagonal when motor inertia is enabled."""
        return np.array(self.mass_matrix_floats(_as_q(q)))

    def coriolis_and_gravity(self, q, qd) -> np.ndarray:
        """c(q, qd) + g(q) (N m): the Newton-Euler torques with qdd = 0."""
        return np.array(self._rne(_as_q(q), _as_q(qd), None, self._g))

    def forward_dynamics(self, q, qd, tau) -> np.ndarray:
        """qdd (rad/s^2) for applied joint torques tau (explicit friction)."""
        return np.array(self.forward_dynamics_floats(_as_q(q), _as_q(qd), _as_q(tau)))

    def friction(self, qd) -> np.ndarray:
        """Friction torque the drives must overcome (same sign as qd), N m; zeros when friction is off."""
        return np.array(self.friction_floats(_as_q(qd)))

    def kinetic_energy(self, q, qd) -> float:
        """0.5 qd^T M(q) qd (J), rotor kinetic energy included when motor inertia is enabled."""
        qdv = _as_q(qd)
        mm = self.mass_matrix_floats(_as_q(q))
        return 0.5 * sum(qdv[i] * mm[i][j] * qdv[j] for i in range(6) for j in range(6))

    def potential_energy(self, q) -> float:
        """sum m_i g z_ci (J): gravitational potential of the links, zero at the shoulder height (world z = 0)."""
        return self.potential_energy_floats(_as_q(q))

    def potential_energy_floats(self, q: Sequence[float]) -> float:
        frames = _frames_floats(q, self._chain)
        energy = 0.0
        for (r, p), m, com in zip(frames, self.params.mass_kg, self.params.com_m, strict=True):
            z = p[2] + r[6] * com[0] + r[7] * com[1] + r[8] * com[2]
            energy += m * self._g * z
        return energy

    def com_positions_world(self, q) -> np.ndarray:
        """Centres of mass of links 1-6 in the world frame, shape (6, 3) (metres)."""
        frames = _frames_floats(_as_q(q), self._chain)
        out = []
        for (r, p), com in zip(frames, self.params.com_m, strict=True):
            out.append([p[k] + r[3 * k] * com[0] + r[3 * k + 1] * com[1] + r[3 * k + 2] * com[2] for k in range(3)])
        return np.array(out)


# The dynamics kernels (numba, see ``_kernel``). ``model`` is ``Puma560Dynamics._model``: per link (cos alpha,
# sin alpha, origin p (3), mass m, first moment h = m r (3), inertia about the frame origin I_o (xx, yy, zz, xy,
# yz, xz)), then the reflected motor inertia G^2 Jm, the viscous coefficient B G^2 and the Coulomb magnitudes
# for qd > 0 and qd < 0, all at the joint.
_MOTOR, _VISCOUS, _COULOMB_POS, _COULOMB_NEG = 15, 16, 17, 18
_ZERO6 = (0.0,) * 6


@_kernel
def _cos_sin(q):
    c, s = np.empty(6), np.empty(6)
    for i in range(6):
        c[i], s[i] = math.cos(q[i]), math.sin(q[i])
    return c, s


@_kernel
def _rne_kernel(model, c, s, qd, qdd, gravity):
    """Rigid-body joint torques (no motor inertia, no friction) by recursive Newton-Euler in the link frames.

    Outward: angular velocity w, angular acceleration wd and linear acceleration vd of each frame origin (base
    acceleration (0, 0, gravity) stands for gravity); link force F = m vd + wd x h + w x (w x h) and moment
    about the origin N = I_o wd + w x (I_o w) + h x vd, with h = m r. Inward (``_backward_forces``):
    f_i = F_i + R f_(i+1), n_i = N_i + R n_(i+1) + p_(i+1) x (R f_(i+1)); tau_i = n_i . z_i.
    """
    forces = np.empty((6, 6))
    wx = wy = wz = 0.0
    ax = ay = az = 0.0  # angular acceleration
    vx, vy, vz = 0.0, 0.0, gravity  # linear acceleration of the origin
    for i in range(6):
        lk = model[i]
        ca, sa, px, py, pz, m, hx, hy, hz = lk[0], lk[1], lk[2], lk[3], lk[4], lk[5], lk[6], lk[7], lk[8]
        oxx, oyy, ozz, oxy, oyz, oxz = lk[9], lk[10], lk[11], lk[12], lk[13], lk[14]
        ci, si = c[i], s[i]
        qdi, qddi = qd[i], qdd[i]
        # acceleration of this origin in the parent frame: vd + wd x p + w x (w x p)
        tx, ty, tz = wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px
        ux = vx + ay * pz - az * py + wy * tz - wz * ty
        uy = vy + az * px - ax * pz + wz * tx - wx * tz
        uz = vz + ax * py - ay * px + wx * ty - wy * tx
        # parent -> child: R^T v with R = Rx(alpha) Rz(theta)
        k = ca * uy + sa * uz
        vx, vy, vz = ci * ux + si * k, ci * k - si * ux, ca * uz - sa * uy
        k = ca * wy + sa * wz
        bx, by, bz = ci * wx + si * k, ci * k - si * wx, ca * wz - sa * wy  # R^T w_parent
        k = ca * ay + sa * az
        ax, ay, az = ci * ax + si * k + by * qdi, ci * k - si * ax - bx * qdi, ca * az - sa * ay + qddi
        wx, wy, wz = bx, by, bz + qdi
        # w x h, then w x (w x h)
        tx, ty, tz = wy * hz - wz * hy, wz * hx - wx * hz, wx * hy - wy * hx
        f = forces[i]
        f[0] = m * vx + ay * hz - az * hy + wy * tz - wz * ty
        f[1] = m * vy + az * hx - ax * hz + wz * tx - wx * tz
        f[2] = m * vz + ax * hy - ay * hx + wx * ty - wy * tx
        # I_o w and I_o wd
        iwx = oxx * wx + oxy * wy + oxz * wz
        iwy = oxy * wx + oyy * wy + oyz * wz
        iwz = oxz * wx + oyz * wy + ozz * wz
        f[3] = oxx * ax + oxy * ay + oxz * az + wy * iwz - wz * iwy + hy * vz - hz * vy
        f[4] = oxy * ax + oyy * ay + oyz * az + wz * iwx - wx * iwz + hz * vx - hx * vz
        f[5] = oxz * ax + oyz * ay + ozz * az + wx * iwy - wy * iwx + hx * vy - hy * vx
    return _backward_forces(model, c, s, forces)


@_kernel
def _force_to_parent(lk, ci, si, fx, fy, fz, nx, ny, nz):
    """A force f and a moment n given in joint frame i+1, expressed in frame i: both rotated by
    R = Rx(alpha) Rz(theta) (link row ``lk``, joint cosine and sine ``ci``, ``si``), the moment moved to frame
    i's origin, n + p x (R f), p the origin of frame i+1 in frame i."""
    ca, sa, px, py, pz = lk[0], lk[1], lk[2], lk[3], lk[4]
    t = si * fx + ci * fy
    fx, fy, fz = ci * fx - si * fy, ca * t - sa * fz, sa * t + ca * fz
    t = si * nx + ci * ny
    nx, ny, nz = ci * nx - si * ny, ca * t - sa * nz, sa * t + ca * nz
    return fx, fy, fz, nx + py * fz - pz * fy, ny + pz * fx - px * fz, nz + px * fy - py * fx


@_kernel
def _backward_forces(model, c, s, forces):
    """The inward pass of Newton-Euler: sum the link forces and moments (rows of ``forces``) from the hand to
    the base, each carried into its parent frame (R v = Rx(alpha) Rz(theta) v, moment shifted by the joint
    origin), and take the joint torques as the z moments."""
    tau = np.empty(6)
    fx = fy = fz = nx = ny = nz = 0.0
    for i in range(5, -1, -1):
        if i < 5:
            fx, fy, fz, nx, ny, nz = _force_to_parent(model[i + 1], c[i + 1], s[i + 1], fx, fy, fz, nx, ny, nz)
        lf = forces[i]
        fx, fy, fz = fx + lf[0], fy + lf[1], fz + lf[2]
        nx, ny, nz = nx + lf[3], ny + lf[4], nz + lf[5]
        tau[i] = nz
    return tau


@_kernel
def _crba_kernel(model, c, s):
    """Rigid-body mass matrix by the composite-rigid-body algorithm (no motor inertia), shape (6, 6).

    Composite bodies (mass, first moment h, inertia about the frame origin) are accumulated from the hand
    inward, each moved into its parent frame (R I R^T plus the shifted-origin terms); column j is the spatial
    force (z x h_j, I_j z) of the composite body j, carried to the base frame by frame.
    """
    mm = np.zeros((6, 6))
    lk = model[5]  # composite of link 6
    cm, chx, chy, chz = lk[5], lk[6], lk[7], lk[8]
    cxx, cyy, czz, cxy, cyz, cxz = lk[9], lk[10], lk[11], lk[12], lk[13], lk[14]
    for j in range(5, -1, -1):
        if j < 5:
            # composite of subtree j+1 (in frame j+1) -> frame j, added to link j
            lk = model[j + 1]
            ca, sa, px, py, pz = lk[0], lk[1], lk[2], lk[3], lk[4]
            cj, sj = c[j + 1], s[j + 1]
            # rotate first moment: Rz then Rx
            t = sj * chx + cj * chy
            rhx, rhy, rhz = cj * chx - sj * chy, ca * t - sa * chz, sa * t + ca * chz
            # Rz I Rz^T
            c2, s2, cs2 = cj * cj, sj * sj, cj * sj
            xx = c2 * cxx - 2.0 * cs2 * cxy + s2 * cyy
            yy = s2 * cxx + 2.0 * cs2 * cxy + c2 * cyy
            xy = cs2 * (cxx - cyy) + (c2 - s2) * cxy
            xz = cj * cxz - sj * cyz
            yz = sj * cxz + cj * cyz
            zz = czz
            # Rx I Rx^T
            ca2, sa2, csa = ca * ca, sa * sa, ca * sa
            yy, zz, yz = (ca2 * yy - 2.0 * csa * yz + sa2 * zz, sa2 * yy + 2.0 * csa * yz + ca2 * zz,
                          csa * (yy - zz) + (ca2 - sa2) * yz)
            xy, xz = ca * xy - sa * xz, sa * xy + ca * xz
            # shift the origin by p: + m (|p|^2 1 - p p^T) + 2 (p . hr) 1 - p hr^T - hr p^T
            pp = px * px + py * py + pz * pz
            ph2 = 2.0 * (px * rhx + py * rhy + pz * rhz)
            xx += cm * (pp - px * px) + ph2 - 2.0 * px * rhx
            yy += cm * (pp - py * py) + ph2 - 2.0 * py * rhy
            zz += cm * (pp - pz * pz) + ph2 - 2.0 * pz * rhz
            xy += -cm * px * py - px * rhy - rhx * py
            yz += -cm * py * pz - py * rhz - rhy * pz
            xz += -cm * px * pz - px * rhz - rhx * pz
            lk = model[j]
            chx, chy, chz = lk[6] + rhx + cm * px, lk[7] + rhy + cm * py, lk[8] + rhz + cm * pz
            cm = lk[5] + cm
            cxx, cyy, czz, cxy, cyz, cxz = lk[9] + xx, lk[10] + yy, lk[11] + zz, lk[12] + xy, lk[13] + yz, \
                lk[14] + xz
        # column j: spatial force of composite j for a unit rate of joint j
        fx, fy, fz = -chy, chx, 0.0
        nx, ny, nz = cxz, cyz, czz
        mm[j, j] = nz
        for i in range(j - 1, -1, -1):
            fx, fy, fz, nx, ny, nz = _force_to_parent(model[i + 1], c[i + 1], s[i + 1], fx, fy, fz, nx, ny, nz)
            mm[i, j] = nz
            mm[j, i] = nz
    return mm


@_kernel
def _friction_kernel(model, inv_width, qd):
    """Friction torque (viscous plus tanh-smoothed Coulomb) and its slope dF/dqd per joint."""
    f, d = np.empty(6), np.empty(6)
    for i in range(6):
        v = qd[i]
        mag = model[i, _COULOMB_POS] if v >= 0.0 else model[i, _COULOMB_NEG]
        th = math.tanh(v * inv_width)
        f[i] = model[i, _VISCOUS] * v + mag * th
        d[i] = model[i, _VISCOUS] + mag * inv_width * (1.0 - th * th)
    return f, d


@_kernel
def gravity_kernel(model, gravity, q):
    """g(q) as a 6-tuple: Newton-Euler with qd = qdd = 0 (the base's (0, 0, g) rotated into each link frame,
    F = m vd, N = h x vd)."""
    c, s = _cos_sin(q)
    forces = np.empty((6, 6))
    vx, vy, vz = 0.0, 0.0, gravity
    for i in range(6):
        lk = model[i]
        ca, sa, m, hx, hy, hz = lk[0], lk[1], lk[5], lk[6], lk[7], lk[8]
        k = ca * vy + sa * vz
        vx, vy, vz = c[i] * vx + s[i] * k, c[i] * k - s[i] * vx, ca * vz - sa * vy
        f = forces[i]
        f[0], f[1], f[2], f[3], f[4], f[5] = m * vx, m * vy, m * vz, hy * vz - hz * vy, hz * vx - hx * vz, \
            hx * vy - hy * vx
    return tuple6(_backward_forces(model, c, s, forces))


@_kernel
def tuple6(a):
    return (a[0], a[1], a[2], a[3], a[4], a[5])


@_kernel
def _forward_dynamics_kernel(model, gravity, inv_width, friction_on, q, qd, tau, implicit_dt, known):
    """qdd (array) from (M + h D) qdd = tau - c - g - F(qd) + D known (``forward_dynamics_floats``)."""
    c, s = _cos_sin(q)
    rhs = _rne_kernel(model, c, s, qd, _ZERO6, gravity)
    mm = _crba_kernel(model, c, s)
    for i in range(6):
        rhs[i] = tau[i] - rhs[i]
    if friction_on:
        fr, slope = _friction_kernel(model, inv_width, qd)
        for i in range(6):
            rhs[i] -= fr[i]
            if implicit_dt > 0.0:
                mm[i, i] += model[i, _MOTOR] + implicit_dt * slope[i]
                rhs[i] += slope[i] * known[i]
            else:
                mm[i, i] += model[i, _MOTOR]
    else:
        for i in range(6):
            mm[i, i] += model[i, _MOTOR]
    return _cholesky_solve6(mm, rhs)


@_kernel
def plant_step_kernel(model, gravity, inv_width, friction_on, q, qd, qdd, tau, h, substeps, leapfrog):
    """``substeps`` steps of h with tau held (``Puma560Plant``): the new (q, qd, qdd) as 6-tuples."""
    qa, qda, qdda = np.empty(6), np.empty(6), np.empty(6)
    qm, qdp, known = np.empty(6), np.empty(6), np.empty(6)
    for i in range(6):
        qa[i], qda[i], qdda[i] = q[i], qd[i], qdd[i]
    half = 0.5 * h
    for _ in range(substeps):
        if leapfrog:
            for i in range(6):
                qm[i] = qa[i] + half * qda[i]
                qdp[i] = qda[i] + half * qdda[i]
                # friction implicit around qd_p: the remaining velocity change is dt qdd - dt/2 qdd_prev
                known[i] = -half * qdda[i]
            acc = _forward_dynamics_kernel(model, gravity, inv_width, friction_on, qm, qdp, tau, h, known)
            for i in range(6):
                qda[i] = qda[i] + h * acc[i]
                qa[i] = qm[i] + half * qda[i]
                qdda[i] = acc[i]
        else:
            acc = _forward_dynamics_kernel(model, gravity, inv_width, friction_on, qa, qda, tau, h, _ZERO6)
            for i in range(6):
                qda[i] = qda[i] + h * acc[i]
                qa[i] = qa[i] + h * qda[i]
                qdda[i] = acc[i]
    return tuple6(qa), tuple6(qda), tuple6(qdda)


@_kernel
def _cholesky_solve6(a, b):
    """Solve A x = b for a symmetric positive definite 6x6 A (only the lower triangle is read) by Cholesky
    factorisation A = L L^T and two triangular solves, unrolled."""
    sqrt = math.sqrt
    a00 = a[0, 0]
    a10, a11 = a[1, 0], a[1, 1]
    a20, a21, a22 = a[2, 0], a[2, 1], a[2, 2]
    a30, a31, a32, a33 = a[3, 0], a[3, 1], a[3, 2], a[3, 3]
    a40, a41, a42, a43, a44 = a[4, 0], a[4, 1], a[4, 2], a[4, 3], a[4, 4]
    a50, a51, a52, a53, a54, a55 = a[5, 0], a[5, 1], a[5, 2], a[5, 3], a[5, 4], a[5, 5]
    d = a00
    if d <= 0.0:
        raise ValueError("mass matrix is not positive definite")
    l00 = sqrt(d)
    r0 = 1.0 / l00
    l10 = (a10) * r0
    l20 = (a20) * r0
    l30 = (a30) * r0
    l40 = (a40) * r0
    l50 = (a50) * r0
    d = a11 - l10 * l10
    if d <= 0.0:
        raise ValueError("mass matrix is not positive definite")
    l11 = sqrt(d)
    r1 = 1.0 / l11
    l21 = (a21 - l20 * l10) * r1
    l31 = (a31 - l30 * l10) * r1
    l41 = (a41 - l40 * l10) * r1
    l51 = (a51 - l50 * l10) * r1
    d = a22 - l20 * l20 - l21 * l21
    if d <= 0.0:
        raise ValueError("mass matrix is not positive definite")
    l22 = sqrt(d)
    r2 = 1.0 / l22
    l32 = (a32 - l30 * l20 - l31 * l21) * r2
    l42 = (a42 - l40 * l20 - l41 * l21) * r2
    l52 = (a52 - l50 * l20 - l51 * l21) * r2
    d = a33 - l30 * l30 - l31 * l31 - l32 * l32
    if d <= 0.0:
        raise ValueError("mass matrix is not positive definite")
    l33 = sqrt(d)
    r3 = 1.0 / l33
    l43 = (a43 - l40 * l30 - l41 * l31 - l42 * l32) * r3
    l53 = (a53 - l50 * l30 - l51 * l31 - l52 * l32) * r3
    d = a44 - l40 * l40 - l41 * l41 - l42 * l42 - l43 * l43
    if d <= 0.0:
        raise ValueError("mass matrix is not positive definite")
    l44 = sqrt(d)
    r4 = 1.0 / l44
    l54 = (a54 - l50 * l40 - l51 * l41 - l52 * l42 - l53 * l43) * r4
    d = a55 - l50 * l50 - l51 * l51 - l52 * l52 - l53 * l53 - l54 * l54
    if d <= 0.0:
        raise ValueError("mass matrix is not positive definite")
    l55 = sqrt(d)
    r5 = 1.0 / l55
    y0 = (b[0]) * r0
    y1 = (b[1] - l10 * y0) * r1
    y2 = (b[2] - l20 * y0 - l21 * y1) * r2
    y3 = (b[3] - l30 * y0 - l31 * y1 - l32 * y2) * r3
    y4 = (b[4] - l40 * y0 - l41 * y1 - l42 * y2 - l43 * y3) * r4
    y5 = (b[5] - l50 * y0 - l51 * y1 - l52 * y2 - l53 * y3 - l54 * y4) * r5
    x = np.empty(6)
    x[5] = (y5) * r5
    x[4] = (y4 - l54 * x[5]) * r4
    x[3] = (y3 - l43 * x[4] - l53 * x[5]) * r3
    x[2] = (y2 - l32 * x[3] - l42 * x[4] - l52 * x[5]) * r2
    x[1] = (y1 - l21 * x[2] - l31 * x[3] - l41 * x[4] - l51 * x[5]) * r1
    x[0] = (y0 - l10 * x[1] - l20 * x[2] - l30 * x[3] - l40 * x[4] - l50 * x[5]) * r0
    return x


# --------------------------------------------------------------------------------------------------------------
# Plant
# --------------------------------------------------------------------------------------------------------------

def load_kernels(dynamics: Puma560Dynamics | None = None) -> None:
    """Compile (or load from the disk cache) every per-tick kernel now, by calling each once, so that a real-time
    loop's first ticks do not pay for it (about 0.3 s from the cache, some seconds on a fresh checkout)."""
    d = dynamics or Puma560Dynamics()
    q, zero = tuple(DOWNWARD_START_Q), (0.0,) * 6
    d.gravity_floats(q)
    plant_step_kernel(d._model, d._g, d._inv_width, d._friction_on, q, zero, zero, zero, 1e-3, 1, True)
    camera_pose_floats(q)
    camera_position_quaternion(q)
    camera_state_floats(q, zero)


#: Downward-looking start configuration (radians) for DEFAULT_TOOL, elbow up: (0, -73.686, 174.756, 0, 78.930, 0)
#: deg. The camera's projection centre is at (0.5, 0.1505, 0.2) m in F, 0.8 m above a table plane 0.6 m below
#: the shoulder; optical axis straight down (-z of F), camera x along -x of F, camera y along +y of F.
#: Manipulability 0.100 (Jacobian condition number 8.2), every joint inside Corke's ranges (``JOINT_RANGES_DEG``).
DOWNWARD_START_Q: Vec6 = (0.0, -1.2860677711864559, 3.0500737477402216, 0.0, 1.3775866770360277, 0.0)

INTEGRATORS = ("leapfrog", "semi_implicit_euler")


class Puma560Plant:
    """The PUMA arm as a 1 kHz plant: ``step(tau)`` advances (q, qd) by ``dt`` with tau held (zero-order hold).

    Integrator ``"leapfrog"`` (default), one forward-dynamics evaluation per step::

        q_m   = q + dt/2 qd                       (half drift)
        qd_p  = qd + dt/2 qdd_prev                (predicted mid-step velocity)
        qdd   = FD(q_m, qd_p, tau)                (friction linearly implicit, see below)
        qd'   = qd + dt qdd                       (kick)
        q'    = q_m + dt/2 qd'                    (half drift)

    With a constant mass matrix and position-dependent forces this is the position Stormer-Verlet (leapfrog)
    scheme, symplectic and second order. Here M(q) and the velocity-dependent terms (Coriolis, centrifugal,
    friction) make it an explicit second-order scheme that is not exactly symplectic: the velocity terms are
    evaluated at the mid-step velocity predicted from the previous acceleration (an O(dt^2) error). Friction is
    taken linearly implicitly, (M + dt D) qdd = ... with D = dF/dqd, so the steep part of the smoothed Coulomb
    law cannot destabilise the step (backward Euler on the friction alone). ``"semi_implicit_euler"``
    (qd' = qd + dt FD(q, qd), q' = q + dt qd') is kept for comparison; ``substeps`` > 1 divides every tick.

    Measured energy error over 10 s of free motion (tau = 0, no friction, motor inertia on, dt = 1 ms, from a
    tilted pose with all joints moving, up to 4.5 rad/s; ``test_energy_is_conserved_in_free_motion``), relative
    to the initial kinetic energy plus the potential energy above its minimum (65.7 J): leapfrog max 1.6e-6,
    semi-implicit Euler max 1.7e-3 (over the 0.1 % budget). Cost: one forward dynamics per tick.

    Counters: ``ticks``, ``last_step_ns``, ``max_step_ns`` (``time.perf_counter_ns``). ``step`` is one compiled
    kernel (``plant_step_kernel``).
    """

    def __init__(self, params: Puma560Parameters | None = None, dt: float = 1e-3,
                 q0: Sequence[float] = DOWNWARD_START_Q, qd0: Sequence[float] = (0.0,) * 6,
                 integrator: str = "leapfrog", substeps: int = 1) -> None:
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
        if int(substeps) < 1:
            raise ValueError("substeps must be >= 1")
        self.dynamics = Puma560Dynamics(params)
        self.params = self.dynamics.params
        self.dt = float(dt)
        self.integrator = integrator
        self.substeps = int(substeps)
        self._h = self.dt / self.substeps
        self.q: tuple[float, ...] = _six("q0", q0)
        self.qd: tuple[float, ...] = _six("qd0", qd0)
        self.qdd: tuple[float, ...] = (0.0,) * 6
        self.ticks = 0
        self.time_s = 0.0
        self.last_step_ns = 0
        self.max_step_ns = 0

    def reset(self, q0: Sequence[float], qd0: Sequence[float] = (0.0,) * 6) -> None:
        self.q, self.qd, self.qdd = _six("q0", q0), _six("qd0", qd0), (0.0,) * 6
        self.ticks, self.time_s, self.last_step_ns, self.max_step_ns = 0, 0.0, 0, 0

    def step(self, tau: Sequence[float]) -> None:
        t0 = time.perf_counter_ns()
        d = self.dynamics
        self.absorb(plant_step_kernel(d._model, d._g, d._inv_width, d._friction_on, self.q, self.qd, self.qdd,
                                       _floats(tau), self._h, self.substeps, self.integrator == "leapfrog"), t0)

    @property
    def constants(self) -> tuple:
        """``plant_step_kernel``'s constants: (model, gravity, inverse friction width, friction on, h,
        substeps, leapfrog)."""
        d = self.dynamics
        return d._model, d._g, d._inv_width, d._friction_on, self._h, self.substeps, self.integrator == "leapfrog"

    def absorb(self, state: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]], start_ns: int) -> None:
        """Take one tick's ``plant_step_kernel`` result (q, qd, qdd), computed here or in a fused tick."""
        self.q, self.qd, self.qdd = state
        self.ticks += 1
        self.time_s = self.ticks * self.dt
        ns = time.perf_counter_ns() - start_ns
        self.last_step_ns = ns
        if ns > self.max_step_ns:
            self.max_step_ns = ns
