"""Arm-dependent speed limit along a path (control.path_limits): joint speeds and torques."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from control.path_limits import arm_speed_limit
from drivers.config import SeekerConfig
from drivers.robot import Robot, load_robot
from planner.cost import expected_time_s
from planner.optimizer import optimize
from planner.paths import LinePath, raster


@pytest.fixture(scope="module")
def setup() -> tuple[SeekerConfig, Robot]:
    cfg = SeekerConfig()
    return cfg, load_robot(cfg)


def _limits(cfg: SeekerConfig) -> tuple[tuple[float, float], tuple[float, float]]:
    return cfg.arm.max_joint_speed_rad_s, (cfg.drives[0].max_torque_nm, cfg.drives[1].max_torque_nm)


def test_limit_keeps_joint_speed_and_torque_within_bounds(
    setup: tuple[SeekerConfig, Robot],
) -> None:
    cfg, robot = setup
    line = LinePath(cfg.path.start_m, cfg.path.end_m)
    speeds, torques = _limits(cfg)
    lim = arm_speed_limit(robot, line, 2.0, speeds, torques, cfg.arm.elbow_sign, samples=201)
    # check the limit independently: finite differences of the inverse kinematics
    for s in np.linspace(0.01, line.length_m - 0.01, 15):
        v = float(lim(np.array([s]))[0])
        h = 1e-5
        q0 = np.array(robot.ik(*line.position_m(s - h), cfg.arm.elbow_sign))
        q1 = np.array(robot.ik(*line.position_m(s + h), cfg.arm.elbow_sign))
        qm = np.array(robot.ik(*line.position_m(s), cfg.arm.elbow_sign))
        dq_ds = (q1 - q0) / (2 * h)
        d2q_ds2 = (q1 - 2 * qm + q0) / (h * h)
        assert np.all(np.abs(dq_ds * v) <= np.array(speeds) * 0.9 * (1 + 1e-4))
        for a in (-2.0, 2.0):
            dq = dq_ds * v
            ddq = dq_ds * a + d2q_ds2 * v * v
            tau = pin.rnea(robot.model, robot.data, qm, dq, ddq)
            friction = np.array(robot.coulomb_nm) + np.array(robot.viscous_nms_per_rad) * np.abs(dq)
            assert np.all(np.abs(tau) + friction <= np.array(torques) * 0.9 * (1 + 1e-3))


def test_a_higher_acceleration_bound_lowers_the_limit(setup: tuple[SeekerConfig, Robot]) -> None:
    cfg, robot = setup
    line = LinePath(cfg.path.start_m, cfg.path.end_m)
    speeds, torques = _limits(cfg)
    low = arm_speed_limit(robot, line, 1.0, speeds, torques, cfg.arm.elbow_sign, samples=101)
    high = arm_speed_limit(robot, line, 4.0, speeds, torques, cfg.arm.elbow_sign, samples=101)
    assert np.all(high.torque_mps <= low.torque_mps + 1e-12)
    assert high.min_mps() < low.min_mps()


def test_raster_with_arm_limits_costs_at_least_as_much(setup: tuple[SeekerConfig, Robot]) -> None:
    cfg, robot = setup
    rp = raster(cfg.path.raster_origin_m, cfg.path.raster_size_m, cfg.sensor.sensing_radius_m)
    speeds, torques = _limits(cfg)
    arm = arm_speed_limit(robot, rp, 2.0, speeds, torques, cfg.arm.elbow_sign, samples=401)
    dens = rp.density()
    free = expected_time_s(optimize(rp.length_m, 2.0, dens), dens)
    tight = optimize(rp.length_m, 2.0, dens, arm)
    assert expected_time_s(tight, dens) >= free - 1e-9
    s = np.linspace(0, rp.length_m, 2001)
    v = np.array([tight.speed_at_position(float(x)) for x in s])
    assert np.all(v <= arm(s) + 1e-9)
    assert math.isfinite(arm.min_mps()) and arm.min_mps() > 0
