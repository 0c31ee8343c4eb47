"""sim.arm: energy conservation, M(q)⁻¹ acceleration, friction, current lag, determinism."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pinocchio as pin
import pytest

from drivers.config import SeekerConfig
from drivers.robot import load_robot
from sim.arm import ArmSim

CFG = SeekerConfig()
PERIOD_S = CFG.control.period_ns * 1e-9
SUBSTEPS = CFG.sim_control.physics_substeps


def test_zero_torque_zero_friction_conserves_energy_over_a_simulated_minute() -> None:
    arm = ArmSim(load_robot(CFG, friction_scale=0.0), substeps=SUBSTEPS)
    arm.reset((0.3, 1.0), (3.0, -5.0))
    e0 = arm.kinetic_energy_j()
    worst = 0.0
    for k in range(60_000):
        arm.step((0.0, 0.0), PERIOD_S)
        if k % 1000 == 999:
            worst = max(worst, abs(arm.kinetic_energy_j() - e0) / e0)
    assert e0 > 1.0
    assert worst < 1e-9
    # the arm really moved through many configurations (coupled, not a trivial spin)
    assert abs(arm.q_rad[0] - 0.3) > 10.0


def test_constant_torque_gives_the_acceleration_m_inverse_predicts() -> None:
    robot = load_robot(CFG, friction_scale=0.0)
    q0 = np.array([0.4, 1.1])
    tau = np.array([3.0, -1.5])
    arm = ArmSim(robot, substeps=SUBSTEPS)
    arm.reset(q0)
    dt = 1e-4
    arm.step(tau, dt)
    m = robot.mass_matrix(q0)
    expected = np.linalg.solve(m, tau)  # at rest h(q, 0) = 0 in the horizontal plane
    measured = arm.dq_rad_s / dt
    assert measured == pytest.approx(expected, rel=1e-3)
    # the mass matrix is not diagonal: a torque on one joint accelerates the other
    assert abs(expected[1]) > 0.1 * abs(tau[1] / m[1, 1])


def test_constant_torque_with_speed_matches_m_inverse_of_tau_minus_h() -> None:
    robot = load_robot(CFG, friction_scale=0.0)
    q0 = np.array([-0.7, 0.8])
    dq0 = np.array([1.5, -2.0])
    tau = np.array([-2.0, 4.0])
    arm = ArmSim(robot, substeps=SUBSTEPS)
    arm.reset(q0, dq0)
    dt = 1e-5
    arm.step(tau, dt)
    h = pin.nonLinearEffects(robot.model, robot.data, q0, dq0)
    expected = np.linalg.solve(robot.mass_matrix(q0), tau - h)
    measured = (arm.dq_rad_s - dq0) / dt
    assert measured == pytest.approx(expected, rel=1e-3, abs=1e-3)


def test_friction_decays_motion_monotonically() -> None:
    robot = load_robot(CFG)
    arm = ArmSim(robot, substeps=SUBSTEPS)
    arm.reset((0.0, 0.5), (1.5, 2.0))
    energy = arm.kinetic_energy_j()
    e0 = energy
    for _ in range(10_000):
        arm.step((0.0, 0.0), PERIOD_S)
        e = arm.kinetic_energy_j()
        assert e <= energy + 1e-12
        energy = e
    assert energy < 1e-4 * e0
    assert np.all(np.abs(arm.dq_rad_s) < 0.05)


def test_more_friction_stops_sooner() -> None:
    speeds = []
    for scale in (1.0, 3.0):
        arm = ArmSim(load_robot(CFG, friction_scale=scale), substeps=SUBSTEPS)
        arm.reset((0.0, 0.5), (4.0, 6.0))
        for _ in range(300):
            arm.step((0.0, 0.0), PERIOD_S)
        speeds.append(float(np.linalg.norm(arm.dq_rad_s)))
    assert speeds[1] < 0.8 * speeds[0]


def test_current_loop_lag_is_first_order() -> None:
    lag = CFG.drives[0].current_loop_tau_s
    arm = ArmSim(load_robot(CFG), substeps=SUBSTEPS, current_lag_s=(lag, 0.0))
    arm.reset((0.0, 0.5))
    arm.step((2.0, 1.0), PERIOD_S)
    applied = arm.tau_applied_nm
    assert applied[0] == pytest.approx(2.0 * (1.0 - math.exp(-PERIOD_S / lag)), rel=1e-12)
    assert applied[1] == 1.0
    arm.step((0.0, 1.0), PERIOD_S)
    assert arm.tau_applied_nm[0] == pytest.approx(applied[0] * math.exp(-PERIOD_S / lag), rel=1e-12)


def test_same_inputs_give_bit_identical_states() -> None:
    rng = np.random.default_rng(7)
    torques = rng.uniform(-5.0, 5.0, size=(2000, 2))
    finals = []
    for _ in range(2):
        arm = ArmSim(load_robot(CFG), substeps=SUBSTEPS, current_lag_s=(2e-4, 2e-4))
        arm.reset((0.1, 0.9))
        for tau in torques:
            arm.step(tau, PERIOD_S)
        finals.append(np.concatenate([arm.q_rad, arm.dq_rad_s, arm.tau_applied_nm]).tobytes())
    assert finals[0] == finals[1]


def test_observer_sees_every_substep_in_order() -> None:
    arm = ArmSim(load_robot(CFG), substeps=SUBSTEPS)
    arm.reset((0.0, 0.5), (1.0, 0.0))
    seen: list[tuple[float, float]] = []
    arm.step((0.0, 0.0), PERIOD_S, observer=lambda t, q: seen.append((t, float(q[0]))))
    assert [t for t, _ in seen] == pytest.approx(
        [PERIOD_S * (k + 1) / SUBSTEPS for k in range(SUBSTEPS)]
    )
    assert seen[-1][1] == arm.q_rad[0]
    assert all(b[1] > a[1] for a, b in itertools.pairwise(seen))
