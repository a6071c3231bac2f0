"""Two-link direct-drive arm model (hw_emulators/models/two_link.py): dynamics identities, integrator, kinematics."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hw_emulators.models import two_link
from hw_emulators.models.two_link import (
    DEFAULT_PARAMETERS,
    TwoLinkParameters,
    TwoLinkPlant,
    coriolis_matrix,
    end_effector_position,
    end_effector_velocity,
    forward_dynamics,
    friction,
    inverse_dynamics,
    inverse_kinematics,
    jacobian,
    jacobian_derivative,
    kinetic_energy,
    mass_matrix,
    workspace_centre,
)

RNG_SEED = 20120
PLACED = TwoLinkParameters(base_position_m=(0.62, -0.18, 0.05), base_yaw_rad=0.7)


def random_states(n: int, seed: int = RNG_SEED) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    rng = random.Random(seed)
    return [((rng.uniform(-math.pi, math.pi), rng.uniform(-math.pi, math.pi)),
             (rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0))) for _ in range(n)]


def test_defaults_are_the_published_parameters() -> None:
    p = DEFAULT_PARAMETERS
    assert (p.p1, p.p2, p.p3) == (3.473, 0.196, 0.242)
    assert p.fd == (5.3, 1.1) and p.fs == (8.45, 2.35)
    assert p.static_friction_slope == 1.0
    assert p.reach_m == pytest.approx((0.05, 0.75))


@pytest.mark.parametrize("bad", [dict(p1=-1.0), dict(p1=0.2, p2=0.196, p3=0.242), dict(fd=(1.0,)),
                                 dict(fs=(-1.0, 0.0)), dict(link_lengths_m=(0.0, 0.3)),
                                 dict(base_position_m=(0.0, 0.0)), dict(nominal_reach_m=0.9)])
def test_invalid_parameters_are_refused(bad: dict) -> None:
    with pytest.raises(ValueError):
        TwoLinkParameters(**bad)


def test_mass_matrix_is_symmetric_positive_definite() -> None:
    for q, _ in random_states(200):
        m = np.array(mass_matrix(q))
        assert m[0, 1] == m[1, 0]
        assert np.linalg.eigvalsh(m).min() > 0.05  # det >= p1 p2 - p2^2 - p3^2 = 0.583, so well away from zero


def test_inverse_and_forward_dynamics_round_trip() -> None:
    rng = random.Random(RNG_SEED + 1)
    for q, qd in random_states(200):
        qdd = (rng.uniform(-20.0, 20.0), rng.uniform(-20.0, 20.0))
        tau = inverse_dynamics(q, qd, qdd)
        assert forward_dynamics(q, qd, tau) == pytest.approx(qdd, abs=1e-10)
        # and the equation of motion term by term
        m, v, f = np.array(mass_matrix(q)), np.array(coriolis_matrix(q, qd)), np.array(friction(qd))
        assert np.allclose(m @ qdd + v @ qd + f, tau, atol=1e-12)


def _mass_matrix_derivative(q, qd, h=1e-6):
    plus = np.array(mass_matrix((q[0] + h * qd[0], q[1] + h * qd[1])))
    minus = np.array(mass_matrix((q[0] - h * qd[0], q[1] - h * qd[1])))
    return (plus - minus) / (2.0 * h)


def test_mass_matrix_derivative_minus_twice_coriolis_is_skew_symmetric() -> None:
    for q, qd in random_states(100):
        s = _mass_matrix_derivative(q, qd) - 2.0 * np.array(coriolis_matrix(q, qd))
        assert np.allclose(s + s.T, 0.0, atol=1e-8)
        assert s[0, 0] == pytest.approx(0.0, abs=1e-8) and s[1, 1] == pytest.approx(0.0, abs=1e-8)


def test_coriolis_matches_the_lagrangian_of_the_kinetic_energy() -> None:
    """Vm qd = M_dot qd - dT/dq (Euler-Lagrange with T = 0.5 qd^T M qd, no potential in a horizontal plane)."""
    h = 1e-6
    for q, qd in random_states(100, seed=RNG_SEED + 2):
        dT_dq = np.array([
            (kinetic_energy((q[0] + h, q[1]), qd) - kinetic_energy((q[0] - h, q[1]), qd)) / (2 * h),
            (kinetic_energy((q[0], q[1] + h), qd) - kinetic_energy((q[0], q[1] - h), qd)) / (2 * h),
        ])
        expected = _mass_matrix_derivative(q, qd) @ qd - dT_dq
        assert np.allclose(np.array(coriolis_matrix(q, qd)) @ qd, expected, atol=1e-7)


def test_kinetic_energy_is_conserved_without_friction_and_torque() -> None:
    """RK4, one step per 1 ms tick, 10 s: the relative drift of 0.5 qd^T M qd must stay below 0.1 %."""
    frictionless = TwoLinkParameters(fd=(0.0, 0.0), fs=(0.0, 0.0))
    plant = TwoLinkPlant(frictionless, dt=1e-3, q0=(0.3, 1.2), qd0=(1.5, -2.5))
    e0 = kinetic_energy(plant.q, plant.qd, frictionless)
    worst = 0.0
    for _ in range(10_000):
        plant.step((0.0, 0.0))
        worst = max(worst, abs(kinetic_energy(plant.q, plant.qd, frictionless) / e0 - 1.0))
    print(f"\nRK4 at 1 ms, 10 s, no friction/torque: worst relative kinetic energy drift {worst:.2e}")
    assert worst < 1e-3
    assert worst < 1e-8  # what RK4 actually achieves here; a regression to Euler would fail this
    assert plant.t == pytest.approx(10.0) and plant.ticks == 10_000


def test_friction_only_removes_energy() -> None:
    plant = TwoLinkPlant(q0=(0.0, 0.5), qd0=(2.0, -3.0))
    energy = kinetic_energy(plant.q, plant.qd)
    for _ in range(500):
        plant.step((0.0, 0.0))
        now = kinetic_energy(plant.q, plant.qd)
        assert now < energy
        energy = now


def test_plant_step_matches_an_accurate_ode_solution() -> None:
    """Held torque over each tick, against scipy's DOP853 at tight tolerances (with friction, 1 s)."""
    p = DEFAULT_PARAMETERS

    def torque(k: int) -> tuple[float, float]:
        t = k * 1e-3
        return 6.0 * math.sin(3.0 * t) + 2.0, 1.5 * math.cos(5.0 * t)

    plant = TwoLinkPlant(p, dt=1e-3, q0=(0.2, 1.0), qd0=(0.1, -0.4))
    state = np.array([0.2, 1.0, 0.1, -0.4])
    for k in range(1000):
        tau = torque(k)
        plant.step(tau)
        sol = solve_ivp(lambda _t, x, tau=tau: [x[2], x[3], *forward_dynamics((x[0], x[1]), (x[2], x[3]), tau, p)],
                        (0.0, 1e-3), state, method="DOP853", rtol=1e-12, atol=1e-13)
        state = sol.y[:, -1]
    assert np.allclose([*plant.q, *plant.qd], state, atol=1e-9)


def test_plant_substeps_and_reset() -> None:
    a = TwoLinkPlant(q0=(0.1, 0.2), qd0=(0.5, 0.5))
    b = TwoLinkPlant(q0=(0.1, 0.2), qd0=(0.5, 0.5), substeps=4)
    for _ in range(200):
        a.step((3.0, -1.0))
        b.step((3.0, -1.0))
    assert a.q == pytest.approx(b.q, abs=1e-10) and a.qd == pytest.approx(b.qd, abs=1e-9)
    assert isinstance(a.q, tuple) and isinstance(a.qd[0], float)
    a.reset((0.0, 1.0))
    assert a.q == (0.0, 1.0) and a.qd == (0.0, 0.0) and a.ticks == 0 and a.t == 0.0
    with pytest.raises(ValueError):
        TwoLinkPlant(dt=0.0)


@pytest.mark.parametrize("params", [DEFAULT_PARAMETERS, PLACED], ids=["default", "placed"])
def test_jacobian_against_finite_differences_of_the_forward_kinematics(params: TwoLinkParameters) -> None:
    h = 1e-7
    for q, qd in random_states(50):
        j = np.array(jacobian(q, params))
        for col in range(2):
            dq = [0.0, 0.0]
            dq[col] = h
            plus = end_effector_position((q[0] + dq[0], q[1] + dq[1]), params)
            minus = end_effector_position((q[0] - dq[0], q[1] - dq[1]), params)
            assert plus[2] == minus[2] == params.base_position_m[2]
            assert np.allclose(j[:, col], [(plus[0] - minus[0]) / (2 * h), (plus[1] - minus[1]) / (2 * h)], atol=1e-7)
        v = end_effector_velocity(q, qd, params)
        assert np.allclose(v, [*(j @ qd), 0.0], atol=1e-12)
        # J_dot against the change of J along qd
        jp = np.array(jacobian((q[0] + h * qd[0], q[1] + h * qd[1]), params))
        jm = np.array(jacobian((q[0] - h * qd[0], q[1] - h * qd[1]), params))
        assert np.allclose(jacobian_derivative(q, qd, params), (jp - jm) / (2 * h), atol=1e-6)


def test_forward_kinematics_of_known_configurations() -> None:
    l1, l2 = DEFAULT_PARAMETERS.link_lengths_m
    assert end_effector_position((0.0, 0.0)) == pytest.approx((l1 + l2, 0.0, 0.0))
    assert end_effector_position((math.pi / 2, -math.pi / 2)) == pytest.approx((l2, l1, 0.0))
    placed = end_effector_position((0.0, 0.0), PLACED)
    bx, by, bz = PLACED.base_position_m
    yaw = PLACED.base_yaw_rad
    assert placed == pytest.approx((bx + (l1 + l2) * math.cos(yaw), by + (l1 + l2) * math.sin(yaw), bz))


@pytest.mark.parametrize("params", [DEFAULT_PARAMETERS, PLACED], ids=["default", "placed"])
@pytest.mark.parametrize("elbow", ["up", "down"])
def test_inverse_kinematics_round_trip(params: TwoLinkParameters, elbow: str) -> None:
    rng = random.Random(RNG_SEED + 3)
    r_min, r_max = params.reach_m
    bx, by, _ = params.base_position_m
    for _ in range(200):
        r = rng.uniform(r_min + 1e-3, r_max - 1e-3)
        a = rng.uniform(-math.pi, math.pi)
        x, y = bx + r * math.cos(a), by + r * math.sin(a)
        q = inverse_kinematics(x, y, elbow, params)
        assert (q[1] >= 0.0) if elbow == "up" else (q[1] <= 0.0)
        assert -math.pi <= q[0] <= math.pi
        px, py, _ = end_effector_position(q, params)
        assert (px, py) == pytest.approx((x, y), abs=1e-12)
    # and from joints to Cartesian and back (same elbow branch)
    for q, _ in random_states(100):
        q = (q[0], abs(q[1]) if elbow == "up" else -abs(q[1]))
        if abs(math.sin(q[1])) < 1e-3:
            continue
        x, y, _ = end_effector_position(q, params)
        back = inverse_kinematics(x, y, elbow, params)
        assert math.remainder(back[0] - q[0], 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
        assert back[1] == pytest.approx(q[1], abs=1e-9)


def test_inverse_kinematics_refuses_unreachable_points_clearly() -> None:
    with pytest.raises(ValueError, match="unreachable"):
        inverse_kinematics(0.9, 0.0)
    with pytest.raises(ValueError, match="unreachable"):
        inverse_kinematics(0.01, 0.02)
    with pytest.raises(ValueError, match="elbow"):
        inverse_kinematics(0.4, 0.1, elbow="left")
    # the boundary itself is reachable (stretched arm)
    assert inverse_kinematics(0.75, 0.0) == pytest.approx((0.0, 0.0), abs=1e-7)


def test_paths_of_two_tenths_of_a_metre_fit_around_the_workspace_centre() -> None:
    """The link-length choice of the datasheet: +-0.2 m in any direction keeps the elbow within 55-145 deg."""
    cx, cy = workspace_centre()
    for k in range(72):
        a = k * math.pi / 36
        q = inverse_kinematics(cx + 0.2 * math.cos(a), cy + 0.2 * math.sin(a))
        assert math.radians(55.0) < q[1] < math.radians(145.0)


def test_compiled_step_matches_its_python_source(monkeypatch: pytest.MonkeyPatch) -> None:
    """The RK4 step is a numba kernel; with the plain-Python originals (``py_func``) 500 ticks under a varying
    torque, with two substeps, give the same states to rounding."""
    def run() -> list[tuple[float, ...]]:
        plant = TwoLinkPlant(dt=1e-3, q0=(0.3, 1.2), qd0=(0.5, -0.4), substeps=2)
        out = []
        for k in range(500):
            plant.step((3.0 * math.sin(0.01 * k), -2.0 * math.cos(0.013 * k)))
            out.append(plant.q + plant.qd + plant.qdd)
        return out

    compiled = run()
    for name in ("_acceleration_kernel", "rk4_kernel"):
        monkeypatch.setattr(two_link, name, getattr(two_link, name).py_func)
    np.testing.assert_allclose(np.array(compiled), np.array(run()), rtol=1e-12, atol=1e-12)
