"""PUMA 560 model: kinematics of Chapter 4 (Eqs. 4-1 to 4-6), frame conventions, AKB dynamics, the plant.

Reference numbers for the dynamics come from the Robotics Toolbox for Python 1.5 (P. Corke), computed once
offline (the toolbox is not a dependency of this project) with ``DHRobot([RevoluteMDH(...)])`` built from
``mdl_puma560akb.m`` (AKB 1986): gravity via ``gravload(q)`` (gravity [0, 0, -9.81]) and the mass matrix via
``inertia(q)`` (G^2 Jm on the diagonal). Two models were evaluated:

* "same parameters": the thesis's lengths (Table 4-1) and the centres of mass moved into the thesis's frames
  (``akb_com_in_thesis_frames``), i.e. exactly this module's model: agreement to 1e-9 tests the implementation;
* "published AKB": AKB's own lengths (d2 = 0.2435, d3 = -0.0934, a3 = -0.0203): agreement to the effect of the
  0.4 mm / 1.2 mm length differences tests the frame mapping. Measured differences: gravity at most 0.0147 N m
  (joint 2 and 3; e.g. qz joint 2: -37.0005 here against -36.9858), mass matrix at most 2.1e-3 kg m^2 (M_11).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize

from hw_emulators.models import puma560 as pm
from hw_emulators.models.puma560 import (
    DEFAULT_TOOL,
    DOWNWARD_START_Q,
    JOINT_RANGES_DEG,
    Puma560Dynamics,
    Puma560Parameters,
    Puma560Plant,
    ToolTransform,
    camera_twist_in_camera_frame,
    forward_kinematics,
    inverse_velocity,
    jacobian,
    joint_frames,
    manipulability,
    tool_pose,
    tool_twist,
)

DATA = Path(__file__).resolve().parents[1] / "data"
RNG_SEED = 20120901

POSES = {
    "qz": [0.0] * 6,
    "qr": [0.0, -math.pi / 2, math.pi / 2, 0.0, 0.0, 0.0],
    "qstretch": [0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.0],
    "qa": [0.3, -0.7, 1.1, 0.4, -0.9, 0.6],
    "qb": [-1.2, 0.5, -0.4, 2.0, 1.3, -0.8],
}

# Robotics Toolbox gravload(q), N m ("same parameters" model).
RTB_GRAVITY_SAME = {
    "qz": [0.0, -37.00052415, 0.23421375, 0.0, 0.0, 0.0],
    "qr": [0.0, -0.78995025, 0.23421375, 0.0, 0.0, 0.0],
    "qstretch": [0.0, -45.71719965, -8.48246175, 0.0, -0.0282528, 0.0],
    "qa": [0.0, -32.20304581918, -3.064562877344, -3.356118978514e-03, 1.408498177829e-02, 0.0],
    "qb": [0.0, -32.78599744969, -0.60045114941, 2.471276485136e-03, -2.677323117090e-02, 0.0],
}
# Robotics Toolbox gravload(q), N m (published AKB model with its own lengths).
RTB_GRAVITY_AKB = {
    "qz": [0.0, -36.98580915, 0.24892875, 0.0, 0.0, 0.0],
    "qr": [0.0, -0.77523525, 0.24892875, 0.0, 0.0, 0.0],
    "qstretch": [0.0, -45.71719965, -8.48246175, 0.0, -0.0282528, 0.0],
    "qa": [0.0, -32.18949240665, -3.051009464817, -3.356118978514e-03, 1.408498177829e-02, 0.0],
    "qb": [0.0, -32.7713559634, -0.5858096631179, 2.471276485136e-03, -2.677323117090e-02, 0.0],
}
# Robotics Toolbox inertia(qa), kg m^2, "same parameters" model (entries below 1e-18 written as 0).
RTB_MASS_QA_SAME = [
    [3.882607782007, -0.5521159963379, -0.1251400260121, 4.675655127904e-04, 7.214697603531e-05, 3.414011440603e-05],
    [-0.5521159963379, 7.472133864704, 0.6425289583014, 7.568954678778e-04, 1.541382771814e-03, -1.220167466532e-05],
    [-0.1251400260121, 0.6425289583014, 1.177710043171, 4.188202472917e-04, 1.348703814888e-03, -1.220167466532e-05],
    [4.675655127904e-04, 7.568954678778e-04, 4.188202472917e-04, 0.2041177399613, 0.0, 2.486439873083e-05],
    [7.214697603531e-05, 1.541382771814e-03, 1.348703814888e-03, 0.0, 0.181694287515, 0.0],
    [3.414011440603e-05, -1.220167466532e-05, -1.220167466532e-05, 2.486439873083e-05, 0.0, 0.20586599086],
]
# Robotics Toolbox inertia(q) diagonal, kg m^2, published AKB model.
RTB_MASS_DIAG_AKB = {
    "qz": [4.273972019374, 6.796688575025, 1.178667696247, 0.203993694374, 0.181694287515, 0.20586599086],
    "qa": [3.880514915773, 7.47161036324, 1.177774130123, 0.204117739961, 0.181694287515, 0.20586599086],
    "qb": [3.968727827986, 6.505399333554, 1.176649371858, 0.204181388689, 0.181694287515, 0.20586599086],
}
# Robotics Toolbox rne(qa, qd, qdd) (no friction), "same parameters" model.
RNE_QD = [0.5, -0.3, 0.8, 1.2, -0.7, 0.9]
RNE_QDD = [0.2, 0.1, -0.3, 0.5, 0.4, -0.6]
RTB_RNE_QA_SAME = [0.738525292719, -32.033623633328, -3.481914861949, 0.098453877545, 0.086220625484,
                   -0.123550524169]


@pytest.fixture(scope="module")
def rigid() -> Puma560Dynamics:
    """No friction, motor inertia on (the Toolbox models with Jm and G)."""
    return Puma560Dynamics(Puma560Parameters(include_friction=False))


@pytest.fixture(scope="module")
def full() -> Puma560Dynamics:
    return Puma560Dynamics()


def random_configurations(n: int, seed: int = RNG_SEED) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-math.pi, math.pi, size=(n, 6))


def mdh_frames(alpha_deg, a, d, q) -> list[np.ndarray]:
    """Independent modified-DH chain, written from Eq. 4-2 as printed (numpy)."""
    out, t = [], np.eye(4)
    for al, aa, dd, th in zip(np.radians(alpha_deg), a, d, q, strict=True):
        ca, sa, c, s = math.cos(al), math.sin(al), math.cos(th), math.sin(th)
        t = t @ np.array([[c, -s, 0.0, aa], [s * ca, c * ca, -sa, -sa * dd], [s * sa, c * sa, ca, ca * dd],
                          [0.0, 0.0, 0.0, 1.0]])
        out.append(t)
    return out


def sdh_frames(alpha_deg, a, d, q) -> list[np.ndarray]:
    """Standard DH chain Rz(theta) Tz(d) Tx(a) Rx(alpha); returns the base frame and frames 1..6."""
    out, t = [np.eye(4)], np.eye(4)
    for al, aa, dd, th in zip(np.radians(alpha_deg), a, d, q, strict=True):
        ca, sa, c, s = math.cos(al), math.sin(al), math.cos(th), math.sin(th)
        t = t @ np.array([[c, -s * ca, s * sa, aa * c], [s, c * ca, -c * sa, aa * s], [0.0, sa, ca, dd],
                          [0.0, 0.0, 0.0, 1.0]])
        out.append(t)
    return out


# ------------------------------------------------------------------------------------------------ kinematics


def test_mechanism_parameters_are_table_4_1() -> None:
    data = tomllib.loads((DATA / "thesis_tables.toml").read_text())["puma560"]
    assert pm.THESIS_LINK_LENGTH_M[1:] == (data["a12"], data["a23"], data["a34"], data["a45"], data["a56"])
    assert pm.THESIS_TWIST_DEG[1:] == (data["alpha12"], data["alpha23"], data["alpha34"], data["alpha45"],
                                       data["alpha56"])
    assert pm.THESIS_JOINT_OFFSET_M[1:5] == (data["S2"], data["S3"], data["S4"], data["S5"])


def test_published_inertial_parameters_are_those_of_the_reference_file() -> None:
    data = tomllib.loads((DATA / "published_robot_parameters.toml").read_text())
    akb, fr = data["puma560_akb"], data["puma560_corke_friction"]
    assert list(pm.AKB_MASS_KG) == akb["mass"]
    assert [list(c) for c in pm.AKB_COM_M] == akb["com"]
    assert [list(i) for i in pm.AKB_INERTIA_KG_M2] == akb["inertia"]
    assert list(pm.AKB_MOTOR_INERTIA_KG_M2) == akb["motor_inertia"]
    assert list(pm.AKB_GEAR_RATIO) == akb["gear_ratio"]
    assert list(pm.CORKE_VISCOUS_NMS_PER_RAD) == fr["viscous"]
    assert list(pm.CORKE_COULOMB_POSITIVE_NM) == fr["coulomb_positive"]
    assert list(pm.CORKE_COULOMB_NEGATIVE_NM) == fr["coulomb_negative"]
    assert [list(r) for r in pm.TOML_JOINT_LIMITS_DEG] == fr["joint_limits_deg"]


def test_frames_follow_eq_4_2_as_printed() -> None:
    for q in random_configurations(20):
        ref = mdh_frames(pm.THESIS_TWIST_DEG, pm.THESIS_LINK_LENGTH_M, pm.THESIS_JOINT_OFFSET_M, q)
        np.testing.assert_allclose(joint_frames(q), np.stack(ref), atol=1e-12)
        np.testing.assert_allclose(forward_kinematics(q), ref[-1], atol=1e-12)


def test_zero_pose_is_the_l_shape() -> None:
    t = forward_kinematics(np.zeros(6))
    np.testing.assert_allclose(t[:3, :3], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(t[:3, 3], [0.4318 - 0.0191, 0.1505, 0.4331], atol=1e-15)
    # theta2 > 0 lowers the upper arm
    assert joint_frames([0, 0.1, 0, 0, 0, 0])[2][2, 3] < 0.0


def test_jacobian_matches_finite_differences_of_forward_kinematics() -> None:
    h = 1e-6
    worst_v = worst_w = 0.0
    for q in random_configurations(200):
        jac = jacobian(q)
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = h
            tp, tm = forward_kinematics(q + dq), forward_kinematics(q - dq)
            v = (tp[:3, 3] - tm[:3, 3]) / (2 * h)
            r_dot = (tp[:3, :3] - tm[:3, :3]) / (2 * h)
            skew = r_dot @ forward_kinematics(q)[:3, :3].T
            w = np.array([skew[2, 1] - skew[1, 2], skew[0, 2] - skew[2, 0], skew[1, 0] - skew[0, 1]]) / 2
            worst_v = max(worst_v, float(np.abs(v - jac[:3, i]).max()))
            worst_w = max(worst_w, float(np.abs(w - jac[3:, i]).max()))
    assert worst_v < 1e-6 and worst_w < 1e-6, (worst_v, worst_w)


MOUNTED_TOOL = ToolTransform(s6_m=0.15, a67_m=0.05, mount_rotation_rpy_rad=(0.01, -0.02, 0.03),
                             mount_offset_m=(0.002, -0.001, 0.003))


def test_tool_pose_applies_the_offsets_and_the_mount_error_in_the_camera_frame() -> None:
    q = np.array(POSES["qa"])
    nominal = forward_kinematics(q) @ np.array([[1, 0, 0, 0.05], [0, 1, 0, 0], [0, 0, 1, 0.15], [0, 0, 0, 1.0]])
    np.testing.assert_allclose(tool_pose(q, ToolTransform(0.15, 0.05)), nominal, atol=1e-14)
    roll, pitch, yaw = MOUNTED_TOOL.mount_rotation_rpy_rad
    rx = np.array([[1, 0, 0], [0, math.cos(roll), -math.sin(roll)], [0, math.sin(roll), math.cos(roll)]])
    ry = np.array([[math.cos(pitch), 0, math.sin(pitch)], [0, 1, 0], [-math.sin(pitch), 0, math.cos(pitch)]])
    rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    mount = np.eye(4)
    mount[:3, :3] = rz @ ry @ rx
    mount[:3, 3] = MOUNTED_TOOL.mount_offset_m
    np.testing.assert_allclose(tool_pose(q, MOUNTED_TOOL), nominal @ mount, atol=1e-14)
    np.testing.assert_allclose(MOUNTED_TOOL.matrix(), np.linalg.inv(forward_kinematics(q)) @ nominal @ mount,
                               atol=1e-12)


def test_camera_twists_are_eq_4_5_and_the_derivative_of_the_camera_pose() -> None:
    rng = np.random.default_rng(RNG_SEED + 1)
    h = 1e-6
    for q in random_configurations(30, RNG_SEED + 2):
        qd = rng.normal(0.0, 0.5, 6)
        v, w = tool_twist(q, qd, MOUNTED_TOOL)
        tp, tm = tool_pose(q + h * qd, MOUNTED_TOOL), tool_pose(q - h * qd, MOUNTED_TOOL)
        np.testing.assert_allclose(v, (tp[:3, 3] - tm[:3, 3]) / (2 * h), atol=1e-7)
        skew = (tp[:3, :3] - tm[:3, :3]) / (2 * h) @ tool_pose(q, MOUNTED_TOOL)[:3, :3].T
        np.testing.assert_allclose(w, [skew[2, 1], skew[0, 2], skew[1, 0]], atol=1e-7)
        # Eq. 4-5 from the joint-6 twist
        jac = jacobian(q)
        p6 = forward_kinematics(q)[:3, 3]
        pc = tool_pose(q, MOUNTED_TOOL)[:3, 3]
        np.testing.assert_allclose(v, jac[:3] @ qd + np.cross(jac[3:] @ qd, pc - p6), atol=1e-13)
        r = tool_pose(q, MOUNTED_TOOL)[:3, :3]
        vc, wc = camera_twist_in_camera_frame(q, qd, MOUNTED_TOOL)
        np.testing.assert_allclose(vc, r.T @ v, atol=1e-13)
        np.testing.assert_allclose(wc, r.T @ w, atol=1e-13)


def test_inverse_velocity_reproduces_the_requested_twist_away_from_singularities() -> None:
    rng = np.random.default_rng(RNG_SEED + 3)
    checked = 0
    worst = 0.0
    candidates = iter(random_configurations(2000, RNG_SEED + 4))
    while checked < 200:
        q = next(candidates)
        if manipulability(q) < 0.01:  # well away from the wrist, elbow and shoulder singularities
            continue
        v, w = rng.normal(0.0, 0.05, 3), rng.normal(0.0, 0.05, 3)
        qd, info = inverse_velocity(q, v, w, MOUNTED_TOOL)
        assert not info.damped and info.damping == 0.0 and info.manipulability >= 0.01
        v2, w2 = tool_twist(q, qd, MOUNTED_TOOL)
        worst = max(worst, float(np.abs(v2 - v).max()), float(np.abs(w2 - w).max()))
        checked += 1
    assert worst < 1e-9, worst


def test_inverse_velocity_damps_at_the_wrist_singularity() -> None:
    v, w = np.array([0.03, -0.04, 0.0]), np.array([0.0, 0.0, 0.05])
    for theta5 in (0.0, 0.003):  # theta5 = 0: axes 4 and 6 aligned; 0.003: close to it
        q = np.array(DOWNWARD_START_Q)
        q[4] = theta5
        qd, info = inverse_velocity(q, v, w)
        assert info.manipulability < pm.DEFAULT_MIN_MANIPULABILITY
        assert info.damped and 0.0 < info.damping <= pm.DEFAULT_MAX_DAMPING
        # damped least squares: |qd| <= |x| / (2 lambda), and the twist is met in the well-conditioned directions
        arm = tool_pose(q)[:3, 3] - forward_kinematics(q)[:3, 3]
        x = np.concatenate([v - np.cross(w, arm), w])
        assert np.linalg.norm(qd) <= np.linalg.norm(x) / (2 * info.damping) + 1e-12
        u, sigma, _ = np.linalg.svd(jacobian(q))
        assert sigma[-1] < 0.01 < sigma[-2]
        residual = u[:, :5].T @ (x - jacobian(q) @ qd)
        assert np.linalg.norm(residual) < 0.05 * np.linalg.norm(x)
    # away from it, no damping (and the damping factor goes to zero continuously at the threshold)
    q[4] = 0.5
    assert not inverse_velocity(q, v, w)[1].damped
    q[4] = 0.0195  # manipulability 0.99 of the threshold
    info = inverse_velocity(q, v, w)[1]
    assert info.damped and info.damping < 0.2 * pm.DEFAULT_MAX_DAMPING


def test_downward_start_pose() -> None:
    t = tool_pose(DOWNWARD_START_Q, DEFAULT_TOOL)
    np.testing.assert_allclose(t[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)  # optical axis straight down
    np.testing.assert_allclose(t[:3, 3], [0.5, 0.1505, 0.2], atol=1e-9)  # 0.8 m above a table at z = -0.6
    np.testing.assert_allclose(t[:3, 0], [-1.0, 0.0, 0.0], atol=1e-9)
    for value, (lo, hi) in zip(np.degrees(DOWNWARD_START_Q), JOINT_RANGES_DEG, strict=True):
        assert lo + 10 < value < hi - 10
    assert manipulability(DOWNWARD_START_Q) > 0.09


# ------------------------------------------------------------------------------------------------ conventions


def test_akb_frames_differ_from_the_thesis_frames_only_by_the_frame_2_origin() -> None:
    """Joint-angle map thesis <-> AKB is the identity; with the thesis's lengths in AKB's split of the shoulder
    offset (d2 = 0.2435, d3 = 0.1505 - 0.2435), every AKB link frame is the thesis's, except frame 2 whose origin
    is 0.093 m further along z2."""
    d_akb = (0.0, 0.2435, 0.1505 - 0.2435, 0.4331, 0.0, 0.0)
    for q in random_configurations(20, RNG_SEED + 5):
        akb = mdh_frames(pm.AKB_TWIST_DEG, pm.THESIS_LINK_LENGTH_M, d_akb, q)
        thesis = joint_frames(q)
        for i in range(6):
            np.testing.assert_allclose(akb[i][:3, :3], thesis[i][:3, :3], atol=1e-12)
            origin_in_thesis = thesis[i][:3, :3].T @ (akb[i][:3, 3] - thesis[i][:3, 3])
            np.testing.assert_allclose(origin_in_thesis, pm.AKB_FRAME_ORIGIN_IN_THESIS_FRAME_M[i], atol=1e-12)
    assert pm.AKB_FRAME_ORIGIN_IN_THESIS_FRAME_M[1] == pytest.approx((0.0, 0.0, 0.093))
    assert pm.akb_com_in_thesis_frames()[1] == pytest.approx((0.068, 0.006, 0.077))


def test_akb_centres_of_mass_land_where_akb_puts_them(rigid: Puma560Dynamics) -> None:
    """The published model (AKB's own lengths and frames) and this one place each centre of mass within the
    length differences (0.4 mm, 1.2 mm) of each other."""
    for q in random_configurations(20, RNG_SEED + 6):
        akb = mdh_frames(pm.AKB_TWIST_DEG, pm.AKB_LINK_LENGTH_M, pm.AKB_JOINT_OFFSET_M, q)
        ref = np.array([f[:3, :3] @ np.array(c) + f[:3, 3] for f, c in zip(akb, pm.AKB_COM_M, strict=True)])
        np.testing.assert_allclose(rigid.com_positions_world(q), ref, atol=1.7e-3)


def test_craig_textbook_table_maps_by_offsets_and_a_sign() -> None:
    alpha = (0.0, -90.0, 0.0, -90.0, 90.0, -90.0)
    a = (0.0, 0.0, 0.4318, 0.0191, 0.0, 0.0)
    d = (0.0, 0.0, 0.1505, 0.4331, 0.0, 0.0)
    for q in random_configurations(20, RNG_SEED + 7):
        craig = mdh_frames(alpha, a, d, q)
        thesis = joint_frames([q[0], q[1], q[2] + math.pi, q[3] + math.pi, -q[4], q[5]])
        np.testing.assert_allclose(craig[5], thesis[5], atol=1e-12)
        for i in (0, 3):
            np.testing.assert_allclose(craig[i], thesis[i], atol=1e-12)
        np.testing.assert_allclose(craig[4][:3, 2], -thesis[4][:3, 2], atol=1e-12)  # joint 5 turns the other way


def test_corke_standard_dh_table_maps_by_offsets() -> None:
    """Corke's standard-DH Puma560 (Robotics Toolbox; pedestal left out): with F = Corke's base turned by pi
    about z and theta = theta_Corke + (0, pi, pi, 0, 0, pi), every joint axis and the joint-6 frame coincide."""
    alpha = (90.0, 0.0, -90.0, 90.0, -90.0, 0.0)
    a = (0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0)
    d = (0.0, 0.0, 0.15005, 0.4318, 0.0, 0.0)
    f_from_corke = np.eye(4)
    f_from_corke[:3, :3] = pm.F_FROM_CORKE_BASE
    offset = np.array(pm.THESIS_FROM_CORKE_OFFSET_RAD)
    for q in random_configurations(20, RNG_SEED + 8):
        corke = [f_from_corke @ t for t in sdh_frames(alpha, a, d, q)]
        thesis = joint_frames(q + offset)
        for i in range(6):  # joint i+1's axis is z of Corke's frame i
            np.testing.assert_allclose(corke[i][:3, 2], thesis[i][:3, 2], atol=1e-12)
        np.testing.assert_allclose(corke[6][:3, :3], thesis[5][:3, :3], atol=1e-12)
        assert np.linalg.norm(corke[6][:3, 3] - thesis[5][:3, 3]) < 2.5e-3  # length differences only
    ranges = np.radians(pm.CORKE_JOINT_RANGES_DEG) + offset[:, None]
    ranges[1] -= 2 * math.pi
    np.testing.assert_allclose(np.radians(JOINT_RANGES_DEG), ranges, atol=1e-12)


# ------------------------------------------------------------------------------------------------ dynamics


@pytest.mark.parametrize("pose", list(POSES))
def test_gravity_agrees_with_the_robotics_toolbox(rigid: Puma560Dynamics, pose: str) -> None:
    g = rigid.gravity(POSES[pose])
    np.testing.assert_allclose(g, RTB_GRAVITY_SAME[pose], rtol=1e-9, atol=1e-9)
    # the published AKB model with its own lengths: the 0.4 mm and 1.2 mm length differences, 0.015 N m
    np.testing.assert_allclose(g, RTB_GRAVITY_AKB[pose], atol=0.016)


def test_mass_matrix_agrees_with_the_robotics_toolbox(rigid: Puma560Dynamics) -> None:
    np.testing.assert_allclose(rigid.mass_matrix(POSES["qa"]), RTB_MASS_QA_SAME, rtol=1e-9, atol=1e-12)
    for pose, diag in RTB_MASS_DIAG_AKB.items():
        np.testing.assert_allclose(np.diag(rigid.mass_matrix(POSES[pose])), diag, atol=2.2e-3)
    np.testing.assert_allclose(rigid.inverse_dynamics(POSES["qa"], RNE_QD, RNE_QDD), RTB_RNE_QA_SAME,
                               rtol=1e-9, atol=1e-12)


def test_gravity_is_the_gradient_of_the_potential_energy(rigid: Puma560Dynamics) -> None:
    h = 1e-6
    for q in random_configurations(20, RNG_SEED + 9):
        grad = [(rigid.potential_energy(q + h * e) - rigid.potential_energy(q - h * e)) / (2 * h) for e in np.eye(6)]
        np.testing.assert_allclose(rigid.gravity(q), grad, atol=1e-7)


@pytest.mark.parametrize("friction", [False, True])
def test_mass_matrix_is_spd_and_the_jacobian_of_inverse_dynamics(friction: bool) -> None:
    dyn = Puma560Dynamics(Puma560Parameters(include_friction=friction))
    rng = np.random.default_rng(RNG_SEED + 10)
    for q in random_configurations(20, RNG_SEED + 11):
        qd = rng.normal(0.0, 1.0, 6)
        m = dyn.mass_matrix(q)
        np.testing.assert_allclose(m, m.T, atol=1e-15)
        assert np.linalg.eigvalsh(m).min() > 0.15  # reflected motor inertia bounds it from below
        base = dyn.inverse_dynamics(q, qd, np.zeros(6))
        h = 1e-3  # inverse dynamics is affine in qdd: the difference quotient is exact up to rounding
        numeric = np.column_stack([(dyn.inverse_dynamics(q, qd, h * e) - base) / h for e in np.eye(6)])
        np.testing.assert_allclose(numeric, m, atol=1e-9)


@pytest.mark.parametrize("friction", [False, True])
def test_forward_dynamics_inverts_inverse_dynamics(friction: bool) -> None:
    dyn = Puma560Dynamics(Puma560Parameters(include_friction=friction))
    rng = np.random.default_rng(RNG_SEED + 12)
    worst = 0.0
    for q in random_configurations(50, RNG_SEED + 13):
        qd, qdd = rng.normal(0.0, 1.0, 6), rng.normal(0.0, 2.0, 6)
        tau = dyn.inverse_dynamics(q, qd, qdd)
        worst = max(worst, float(np.abs(dyn.forward_dynamics(q, qd, tau) - qdd).max()))
    assert worst < 1e-9, worst


def test_friction_is_the_published_motor_friction_seen_at_the_joints(full: Puma560Dynamics) -> None:
    # joint 1: G < 0, so qd > 0 turns the motor negatively (Tc- = -0.435); joint 2: G > 0 (Tc+ = 0.126);
    # joint 3: G < 0 and qd < 0, so the motor turns positively (Tc+ = 0.132)
    f = full.friction([1.0, 1.0, -1.0, 0.0, 0.0, 0.0])
    assert f[0] == pytest.approx(1.48e-3 * 62.6111 ** 2 + 62.6111 * 0.435 * math.tanh(100.0), rel=1e-12)
    assert f[1] == pytest.approx(0.817e-3 * 107.815 ** 2 + 107.815 * 0.126 * math.tanh(100.0), rel=1e-12)
    assert f[2] == pytest.approx(-(1.38e-3 * 53.7063 ** 2 + 53.7063 * 0.132 * math.tanh(100.0)), rel=1e-12)
    assert f[3] == 0.0
    # smooth through zero, odd in sign, and off when disabled
    small = full.friction([1e-4] * 6)
    assert np.all(small > 0) and np.all(small < 1.0)
    assert np.all(Puma560Dynamics(Puma560Parameters(include_friction=False)).friction([1.0] * 6) == 0.0)


def test_kinetic_energy_includes_the_rotors() -> None:
    on = Puma560Dynamics(Puma560Parameters(include_friction=False))
    off = Puma560Dynamics(Puma560Parameters(include_friction=False, include_motor_inertia=False))
    q, qd = POSES["qb"], [0.3, -0.2, 0.5, 1.0, -1.0, 2.0]
    rotors = 0.5 * sum(g * g * jm * v * v for g, jm, v in zip(pm.AKB_GEAR_RATIO, pm.AKB_MOTOR_INERTIA_KG_M2, qd,
                                                              strict=True))
    assert on.kinetic_energy(q, qd) - off.kinetic_energy(q, qd) == pytest.approx(rotors, rel=1e-12)


# ------------------------------------------------------------------------------------------------ plant


def minimum_potential_energy(dyn: Puma560Dynamics) -> float:
    """Lowest potential over all configurations (arm hanging down), by minimisation from a few starts."""
    starts = [np.zeros(6), np.array([0, 1.5, 1.6, 0, 0, 0]), np.array([0, 1.5, -1.5, 0, 1.0, 0]),
              np.array([0, -1.6, 0.0, 0, 0, 0])]
    return min(float(minimize(dyn.potential_energy, x0, method="BFGS", tol=1e-12).fun) for x0 in starts)


def test_energy_is_conserved_in_free_motion() -> None:
    """tau = 0, no friction, motor inertia on, dt = 1 ms, 10 s from a tilted pose with all joints moving.

    Reference energy: the initial kinetic energy plus the potential energy above the lowest possible one (the
    energy the motion can exchange), 65.7 J here. Measured drift: max 1.6e-6 of it for the leapfrog scheme;
    semi-implicit Euler drifts 1.7e-3 (kept out of the default for that reason)."""
    params = Puma560Parameters(include_friction=False)
    q0, qd0 = [0.2, -0.3, 0.4, 0.5, 0.8, -0.3], [0.5, -0.4, 0.6, 1.0, -0.8, 1.2]
    plant = Puma560Plant(params, dt=1e-3, q0=q0, qd0=qd0)
    dyn = plant.dynamics
    e0 = dyn.kinetic_energy(q0, qd0) + dyn.potential_energy(q0)
    reference = dyn.kinetic_energy(q0, qd0) + dyn.potential_energy(q0) - minimum_potential_energy(dyn)
    assert reference > 60.0
    zero = (0.0,) * 6
    worst = 0.0
    for k in range(10_000):
        plant.step(zero)
        if k % 20 == 19:
            e = dyn.kinetic_energy(plant.q, plant.qd) + dyn.potential_energy(plant.q)
            worst = max(worst, abs(e - e0))
    assert plant.ticks == 10_000 and plant.time_s == pytest.approx(10.0)
    assert max(abs(v) for v in plant.qd) > 1.0  # it really moved
    assert worst / reference < 1e-3, worst / reference
    assert worst / reference < 1e-5  # what the scheme actually achieves (1.6e-6 measured)


def test_gravity_torque_holds_a_static_pose() -> None:
    plant = Puma560Plant(Puma560Parameters(include_friction=False), dt=1e-3, q0=POSES["qa"])
    tau = tuple(plant.dynamics.gravity_floats(POSES["qa"]))
    for _ in range(1000):
        plant.step(tau)
    assert max(abs(a - b) for a, b in zip(plant.q, POSES["qa"], strict=True)) < 1e-9
    assert max(abs(v) for v in plant.qd) < 1e-9


def test_friction_only_dissipates_and_stays_stable() -> None:
    plant = Puma560Plant(dt=1e-3, q0=DOWNWARD_START_Q, qd0=[0.3, -0.2, 0.4, 1.0, -1.0, 1.5])
    dyn = plant.dynamics
    energy = dyn.kinetic_energy(plant.q, plant.qd) + dyn.potential_energy(plant.q)
    zero = (0.0,) * 6
    for _ in range(2000):
        plant.step(zero)
        e = dyn.kinetic_energy(plant.q, plant.qd) + dyn.potential_energy(plant.q)
        assert e <= energy + 1e-6
        energy = e
    assert all(math.isfinite(v) for v in plant.q + plant.qd)


KERNELS = ("_frames_kernel", "_tool_pose_kernel", "_camera_pose_kernel", "_camera_state_kernel",
           "_joint_rate_kernel", "_cos_sin", "_rne_kernel", "_force_to_parent", "_backward_forces", "_crba_kernel",
           "_friction_kernel", "gravity_kernel", "tuple6", "_forward_dynamics_kernel", "plant_step_kernel",
           "_cholesky_solve6", "_rotation_quaternion_kernel", "camera_position_quaternion_kernel")


def test_per_tick_code_is_compiled() -> None:
    import numba

    pm.load_kernels()
    for name in KERNELS:
        kernel = getattr(pm, name)
        assert isinstance(kernel, numba.core.registry.CPUDispatcher), name
    for name in ("plant_step_kernel", "gravity_kernel", "_camera_pose_kernel", "_camera_state_kernel"):
        assert getattr(pm, name).signatures, f"{name} was not compiled by load_kernels"
    plant = Puma560Plant()
    plant.step((0.0,) * 6)
    assert isinstance(plant.q, tuple) and all(type(v) is float for v in plant.q + plant.qd)
    assert plant.last_step_ns > 0 and plant.max_step_ns >= plant.last_step_ns


def _kernel_outputs(seed: int) -> list[np.ndarray]:
    """Everything the per-tick path computes, for seeded random states (flattened)."""
    rng = np.random.default_rng(seed)
    dyn = Puma560Dynamics()
    tool = ToolTransform(0.15, 0.05, (0.01, -0.02, 0.03), (0.002, 0.001, -0.003))
    out = []
    for _ in range(20):
        q, qd = tuple(rng.uniform(-3, 3, 6).tolist()), tuple(rng.uniform(-2, 2, 6).tolist())
        tau, known = tuple(rng.uniform(-30, 30, 6).tolist()), tuple(rng.uniform(-1e-3, 1e-3, 6).tolist())
        out += [dyn.gravity_floats(q), dyn.forward_dynamics_floats(q, qd, tau),
                dyn.forward_dynamics_floats(q, qd, tau, 1e-3, known), dyn.mass_matrix_floats(q),
                dyn.inverse_dynamics(q, qd, tau), dyn.friction_floats(qd), sum(pm.camera_pose_floats(q, tool), ()),
                sum(pm.camera_state_floats(q, qd, tool), ()), sum(pm.camera_position_quaternion(q, tool), ()),
                jacobian(q),
                np.concatenate(pm.joint_rate_for_camera_twist(q, rng.uniform(-0.1, 0.1, 6), tool)[:1])]
    plant = Puma560Plant(q0=tuple(rng.uniform(-1, 1, 6).tolist()))
    for k in range(200):
        plant.step(tuple(float(5.0 * math.sin(0.01 * k + i)) for i in range(6)))
    out.append(plant.q + plant.qd + plant.qdd)
    return [np.ravel(np.asarray(v, dtype=float)) for v in out]


def test_compiled_kernels_match_their_python_source(monkeypatch: pytest.MonkeyPatch) -> None:
    """numba compiles the same arithmetic in the same order (no fastmath): the results agree with the plain-Python
    originals (``py_func``) to rounding, over a seeded sweep of states, the plant over 200 steps included."""
    compiled = _kernel_outputs(3)
    for name in KERNELS:  # the originals look their callees up in the module, so all of them run as Python
        monkeypatch.setattr(pm, name, getattr(pm, name).py_func)
    python = _kernel_outputs(3)
    for a, b in zip(compiled, python, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_pose_streams_carry_the_camera_pose_as_a_unit_quaternion(seed: int) -> None:
    """camera_position_quaternion is camera_pose_floats with R as (w, x, y, z): unit norm, the same rotation back
    (every branch of Shepperd's method: poses with each of w, x, y, z the largest component)."""
    rng = np.random.default_rng(seed)
    tool = ToolTransform(0.15, 0.05, (0.01, -0.02, 0.03), (0.002, 0.001, -0.003))
    largest = set()
    for _ in range(200):
        q = tuple(rng.uniform(-3, 3, 6).tolist())
        r, p = pm.camera_pose_floats(q, tool)
        position, (w, x, y, z) = pm.camera_position_quaternion(q, tool)
        assert position == p
        assert math.isclose(w * w + x * x + y * y + z * z, 1.0, rel_tol=1e-12)
        back = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(back, np.reshape(r, (3, 3)), atol=1e-12)
        largest.add(int(np.argmax(np.abs((w, x, y, z)))))
    assert largest == {0, 1, 2, 3}
