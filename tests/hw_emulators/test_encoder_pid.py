"""Encoders, the differenced velocity, the joint PID, and the closed loop of the PUMA workstation (Section 5.1).

The closed-loop test drives the PUMA plant (AKB dynamics with Corke friction, motor inertia, leapfrog at 1 kHz)
with the default PID and gravity feedforward, reading quantised encoders and the filtered backward-difference
velocity, along a camera motion like the thesis's Exp. I: a constant tool twist of 0.05 m/s (along -y of F) and
0.05 rad/s (about -z of F, i.e. about the optical axis, which points down), faded in over 0.5 s with a cosine
ramp (a step would ask for infinite joint acceleration), for 9 s, from ``DOWNWARD_START_Q`` (camera 0.8 m above
a table 0.6 m below the shoulder, looking straight down). The desired joint trajectory comes from Eq. 4-6
(``inverse_velocity``), integrated with RK4 every 5 ms and interpolated by cubic Hermite splines.

Measured on this machine (``python -m pytest tests/hw_emulators/test_encoder_pid.py -s`` prints them):
joint errors RMS 0.008-0.022 mrad, max 0.04-0.21 mrad (start transient), max after the first second below
0.08 mrad; camera twist from the measured joints (velocity estimate low-passed at 10 Hz for reporting) follows
the request with RMS errors of about 1 mm/s and 3 mrad/s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.interpolate import CubicHermiteSpline

from hw_emulators.control.pid import (
    PUMA560_PID_GAINS,
    JointPID,
    Puma560JointController,
    Puma560PIDGains,
    describe_gains,
)
from hw_emulators.models.encoder import (
    PUMA560_COUNTS_PER_REV,
    PUMA560_GEAR_RATIO,
    BackwardDifferenceVelocity,
    Encoder,
    JointEncoders,
)
from hw_emulators.models.puma560 import (
    DEFAULT_TOOL,
    DOWNWARD_START_Q,
    JOINT_RANGES_DEG,
    Puma560Plant,
    camera_state_floats,
    inverse_velocity,
    tool_pose,
)

DT = 1e-3

# ------------------------------------------------------------------------------------------------ encoders


def test_encoder_resolution_and_quantisation() -> None:
    enc = Encoder(1000, -62.6111)
    assert enc.resolution_rad == pytest.approx(2 * math.pi / (1000 * 62.6111))
    rng = np.random.default_rng(1)
    for q in rng.uniform(-3.0, 3.0, 500):
        qm = enc.read(float(q))
        assert abs(qm - q) <= 0.5 * enc.resolution_rad + 1e-15
        # the count is the motor angle in counts, signed like G q
        assert enc.counts == round(q * -62.6111 * 1000 / (2 * math.pi))
    assert enc.reads == 500
    assert enc.read(0.0) == 0.0
    # a true angle between two counts reads as the nearer one
    assert enc.read(0.49 * enc.resolution_rad) == 0.0
    assert enc.read(0.51 * enc.resolution_rad) == pytest.approx(enc.resolution_rad)
    with pytest.raises(ValueError):
        Encoder(0, 10.0)
    with pytest.raises(ValueError):
        Encoder(1000, 0.0)


def test_puma_encoders() -> None:
    encs = JointEncoders()
    expected = [2 * math.pi / (c * abs(g)) for c, g in zip(PUMA560_COUNTS_PER_REV, PUMA560_GEAR_RATIO, strict=True)]
    assert encs.resolution_rad == pytest.approx(expected)
    assert min(expected) > 7e-5 and max(expected) < 1.2e-4  # 0.07-0.12 mrad at the joints
    q = (0.1, -0.2, 0.3, -0.4, 0.5, -0.6)
    qm = encs.read(q)
    assert isinstance(qm, tuple) and len(qm) == 6
    assert all(abs(a - b) <= 0.5 * r + 1e-15 for a, b, r in zip(qm, q, encs.resolution_rad, strict=True))
    assert tuple(e.read(x) for e, x in zip(encs.encoders, q, strict=True)) == qm


def test_backward_difference_velocity_filters_a_ramp_and_a_step() -> None:
    est = BackwardDifferenceVelocity(DT, cutoff_hz=50.0)
    assert est.alpha == pytest.approx(1 - math.exp(-2 * math.pi * 50.0 * DT))
    assert est.update(0.0) == 0.0  # first sample: no difference yet
    for k in range(1, 400):
        v = est.update(0.3 * k * DT)
    assert v == pytest.approx(0.3, rel=1e-9)
    # first-order step response of the differenced signal: one tick of a unit step in velocity
    est = BackwardDifferenceVelocity(DT, cutoff_hz=10.0, n_joints=2)
    est.reset((0.0, 0.0), (0.0, 0.0))
    out = [est.update((1.0 * k * DT, -2.0 * k * DT)) for k in range(1, 200)]
    tau = 1 / (2 * math.pi * 10.0)
    n = 16  # about one time constant
    assert out[n - 1][0] == pytest.approx(1 - math.exp(-n * DT / tau), rel=1e-9)
    assert out[-1][1] == pytest.approx(-2.0 * (1 - math.exp(-199 * DT / tau)), rel=1e-6)
    assert est.updates == 199


def test_an_update_after_missed_periods_differences_over_the_time_that_passed() -> None:
    steady, gappy = BackwardDifferenceVelocity(DT, 10.0), BackwardDifferenceVelocity(DT, 10.0)
    tau = 1 / (2 * math.pi * 10.0)
    last = 0
    for k in range(400):
        steady.update(0.3 * k * DT)
        if k % 3 != 1:  # a third of the ticks missed: the next update spans two periods
            gappy.update(0.3 * k * DT, periods=max(1, k - last))
            last = k
    assert gappy.velocity[0] == pytest.approx(0.3, rel=1e-6)  # not 1.5x (the nominal dt for every update)
    # the filter's step response is that of the real time: one update over 16 periods = 16 updates of one
    one, many = BackwardDifferenceVelocity(DT, 10.0), BackwardDifferenceVelocity(DT, 10.0)
    one.update(0.0), many.update(0.0)
    one.update(16 * DT, periods=16)
    for k in range(1, 17):
        many.update(k * DT)
    assert one.velocity[0] == pytest.approx(1 - math.exp(-16 * DT / tau), rel=1e-9)
    assert many.velocity[0] == pytest.approx(one.velocity[0], rel=1e-9)


def test_velocity_of_quantised_slow_motion_is_unbiased() -> None:
    encs = JointEncoders()
    est = BackwardDifferenceVelocity(DT, 50.0)
    speeds = (0.05, -0.03, 0.02, 0.1, -0.07, 0.2)
    out = []
    for k in range(3000):
        out.append(est.update(encs.read(tuple(s * k * DT for s in speeds))))
    mean = np.mean(np.array(out[500:]), axis=0)
    np.testing.assert_allclose(mean, speeds, rtol=0.02)


# ------------------------------------------------------------------------------------------------ PID


def test_pid_terms_feedforward_and_counters() -> None:
    pid = JointPID(kp=(10.0, 20.0), ki=(0.0, 100.0), kd=(1.0, 2.0), torque_limit=(100.0, 100.0), dt=DT)
    tau = pid.update((1.0, 0.5), (0.1, 0.0), (0.9, 0.5), (0.0, 0.2), tau_feedforward=(3.0, -4.0))
    assert tau[0] == pytest.approx(3.0 + 10.0 * 0.1 + 1.0 * 0.1)
    assert tau[1] == pytest.approx(-4.0 + 0.0 + 2.0 * (0.0 - 0.2))
    tau = pid.update((0.0, 0.01), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    assert tau[1] == pytest.approx(20.0 * 0.01 + 100.0 * 0.01 * DT)
    assert pid.ticks == 2 and pid.saturations == [0, 0] and pid.last_update_ns > 0
    pid.reset()
    assert pid.ticks == 0 and pid.integral == [0.0, 0.0]


def test_pid_saturates_and_does_not_wind_up() -> None:
    pid = JointPID(kp=(100.0,), ki=(1000.0,), kd=(0.0,), torque_limit=(5.0,), dt=DT)
    for _ in range(2000):  # a large error held for 2 s: saturated the whole time
        tau = pid.update((1.0,), (0.0,), (0.0,), (0.0,))
        assert tau == (5.0,)
    assert pid.saturations == [2000]
    assert pid.windup_holds[0] > 1990
    assert pid.integral[0] < 0.02  # held, not 2 rad s
    # the error reverses: the output leaves saturation at once (no wound-up integral to unwind)
    tau = pid.update((0.0,), (0.0,), (0.02,), (0.0,))
    assert -5.0 < tau[0] < 0.0 + 1000.0 * pid.integral[0]
    # the integral term alone is capped at the limit
    pid = JointPID(kp=(0.0,), ki=(1000.0,), kd=(0.0,), torque_limit=(5.0,), dt=DT)
    for _ in range(10_000):
        pid.update((1.0,), (0.0,), (0.0,), (0.0,))
    assert 1000.0 * abs(pid.integral[0]) <= 5.0 + 1e-12


def test_default_gains_are_documented() -> None:
    text = describe_gains()
    assert "54000.0" in text and len(text.splitlines()) == 7
    assert PUMA560_PID_GAINS.gravity_feedforward
    assert PUMA560_PID_GAINS.torque_limit_nm == (97.6, 186.4, 89.4, 24.2, 20.1, 21.3)
    with pytest.raises(ValueError):
        Puma560JointController(DT, None, PUMA560_PID_GAINS)


# ------------------------------------------------------------------------------------------------ closed loop

V_WORLD = np.array([0.0, -0.05, 0.0])  # m/s
W_WORLD = np.array([0.0, 0.0, -0.05])  # rad/s (about the downward optical axis)
RAMP_S = 0.5
DURATION_S = 9.0


def ramp(t: float) -> float:
    return 0.5 * (1.0 - math.cos(math.pi * t / RAMP_S)) if t < RAMP_S else 1.0


def desired_joint_trajectory(h: float = 0.005) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q_d, qd_d at 1 kHz from Eq. 4-6, integrated by RK4 every h seconds and Hermite-interpolated."""
    def f(t: float, q: np.ndarray) -> np.ndarray:
        qd, info = inverse_velocity(q, ramp(t) * V_WORLD, ramp(t) * W_WORLD, DEFAULT_TOOL)
        assert not info.damped
        return qd

    nodes = np.arange(0.0, DURATION_S + h / 2, h)
    q = np.array(DOWNWARD_START_Q)
    qs, qds = [q], []
    for t in nodes[:-1]:
        k1 = f(t, q)
        k2 = f(t + h / 2, q + h / 2 * k1)
        k3 = f(t + h / 2, q + h / 2 * k2)
        k4 = f(t + h, q + h * k3)
        qds.append(k1)
        q = q + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        qs.append(q)
    qds.append(f(nodes[-1], q))
    spline = CubicHermiteSpline(nodes, np.array(qs), np.array(qds))
    ticks = np.arange(round(DURATION_S / DT)) * DT
    return ticks, spline(ticks), spline.derivative()(ticks)


def run_closed_loop(gains: Puma560PIDGains, report_cutoff_hz: float = 10.0) -> dict:
    ticks, q_des, qd_des = desired_joint_trajectory()
    plant = Puma560Plant(dt=DT, q0=DOWNWARD_START_Q)
    controller = Puma560JointController(DT, plant.dynamics.gravity_floats, gains)
    encoders = JointEncoders()
    velocity = BackwardDifferenceVelocity(DT, gains.velocity_cutoff_hz)
    velocity_report = BackwardDifferenceVelocity(DT, report_cutoff_hz)
    q_m0 = encoders.read(plant.q)
    velocity.reset(q_m0, (0.0,) * 6)
    velocity_report.reset(q_m0, (0.0,) * 6)
    errors = np.empty((len(ticks), 6))
    twist_error = np.empty((len(ticks), 6))
    for k, t in enumerate(ticks):
        q_m = encoders.read(plant.q)
        qd_m = velocity.update(q_m)
        q_d, qd_d = tuple(q_des[k]), tuple(qd_des[k])
        tau = controller.update(q_d, qd_d, q_m, qd_m)
        errors[k] = q_des[k] - np.array(plant.q)
        _, _, v, w, _, _ = camera_state_floats(q_m, velocity_report.update(q_m), DEFAULT_TOOL)
        twist_error[k, :3] = np.array(v) - ramp(t) * V_WORLD
        twist_error[k, 3:] = np.array(w) - ramp(t) * W_WORLD
        plant.step(tau)
    after = round(1.0 / DT)
    return {
        "q_des_end": q_des[-1],
        "rms_mrad": np.sqrt((errors ** 2).mean(axis=0)) * 1e3,
        "max_mrad": np.abs(errors).max(axis=0) * 1e3,
        "max_after_1s_mrad": np.abs(errors[after:]).max(axis=0) * 1e3,
        "twist_rms_v_mm_s": np.sqrt((twist_error[:, :3] ** 2).mean(axis=0)) * 1e3,
        "twist_rms_w_mrad_s": np.sqrt((twist_error[:, 3:] ** 2).mean(axis=0)) * 1e3,
        "saturations": list(controller.pid.saturations),
        "final_camera": tool_pose(plant.q, DEFAULT_TOOL),
    }


@pytest.fixture(scope="module")
def tracking() -> dict:
    return run_closed_loop(PUMA560_PID_GAINS)


def test_camera_motion_stays_in_the_joint_ranges_and_looks_down(tracking: dict) -> None:
    for value, (lo, hi) in zip(np.degrees(tracking["q_des_end"]), JOINT_RANGES_DEG, strict=True):
        assert lo < value < hi
    cam = tracking["final_camera"]
    assert cam[2, 2] < -0.999  # still looking down
    travelled = DURATION_S - RAMP_S / 2  # the cosine ramp loses half its length
    np.testing.assert_allclose(cam[:3, 3], np.array([0.5, 0.1505, 0.2]) + travelled * V_WORLD, atol=1e-3)


def test_pid_tracks_a_camera_motion_with_quantised_encoders(tracking: dict) -> None:
    np.set_printoptions(precision=4, suppress=True)
    print("\njoint tracking error RMS (mrad):", tracking["rms_mrad"])
    print("joint tracking error max (mrad):", tracking["max_mrad"])
    print("joint tracking error max after 1 s (mrad):", tracking["max_after_1s_mrad"])
    print("measured camera twist error RMS: v (mm/s)", tracking["twist_rms_v_mm_s"], " omega (mrad/s)",
          tracking["twist_rms_w_mrad_s"])
    assert np.all(tracking["max_mrad"] < 0.5)  # well below 1 mrad, including the start transient
    assert np.all(tracking["max_after_1s_mrad"] < 0.15)
    assert np.all(tracking["rms_mrad"] < 0.05)
    assert tracking["saturations"] == [0] * 6
    # the requested twist is 50 mm/s and 50 mrad/s
    assert np.all(tracking["twist_rms_v_mm_s"] < 3.0)
    assert np.all(tracking["twist_rms_w_mrad_s"] < 6.0)


def test_pid_without_gravity_feedforward_still_tracks() -> None:
    stats = run_closed_loop(Puma560PIDGains(gravity_feedforward=False))
    assert np.all(stats["max_mrad"] < 1.0)
    assert np.all(stats["max_after_1s_mrad"] < 0.15)
