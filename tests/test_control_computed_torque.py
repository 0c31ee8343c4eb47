"""Computed torque: the commanded torque produces the commanded task acceleration."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from control.computed_torque import ComputedTorque, CtStatus, torque_envelope
from control.path_setup import path_from_config
from drivers.config import PathConfig, SeekerConfig
from drivers.errors import TrialError
from drivers.robot import load_robot
from planner.policies import plan

CFG = SeekerConfig()


def _task_accel(robot, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
    m, d, f = robot.model, robot.data, robot.tool_frame_id
    ddq = pin.aba(m, d, q, dq, tau)
    pin.forwardKinematics(m, d, q, dq, ddq)
    return np.array(pin.getFrameClassicalAcceleration(m, d, f, pin.LOCAL_WORLD_ALIGNED).linear[:2])


@pytest.mark.parametrize(
    "q1,q2,w1,w2", [(0.3, 1.2, 0.5, -0.7), (1.9, 0.8, -1.0, 2.0), (2.5, 1.6, 0.0, 0.0)]
)
def test_torque_gives_the_commanded_task_acceleration(
    q1: float, q2: float, w1: float, w2: float
) -> None:
    robot = load_robot(CFG, friction_scale=0.0)  # aba has no friction: compare without it
    ct = ComputedTorque(robot.model, robot.tool_frame_id, 2500.0, 100.0, (1e6, 1e6))
    q, dq = np.array([q1, q2]), np.array([w1, w2])
    x_now = np.array(robot.tool_position(q))
    v_now = np.array(robot.tool_velocity(q, dq))
    x_ref = x_now + np.array([0.001, -0.002])
    v_ref = v_now + np.array([0.01, 0.02])
    a_ref = np.array([1.5, -0.5])
    assert ct.update(q, dq, x_ref, v_ref, a_ref) == CtStatus.OK
    np.testing.assert_allclose(ct.x_m, x_now, atol=1e-12)
    np.testing.assert_allclose(ct.v_mps, v_now, atol=1e-12)
    wanted = a_ref + 100.0 * (v_ref - v_now) + 2500.0 * (x_ref - x_now)
    np.testing.assert_allclose(_task_accel(robot, q, dq, ct.tau_nm), wanted, rtol=1e-9, atol=1e-9)


def test_friction_is_fed_forward() -> None:
    robot = load_robot(CFG)
    ct = ComputedTorque(robot.model, robot.tool_frame_id, 2500.0, 100.0, (1e6, 1e6), 0.01)
    nofr = load_robot(CFG, friction_scale=0.0)
    ct0 = ComputedTorque(nofr.model, nofr.tool_frame_id, 2500.0, 100.0, (1e6, 1e6), 0.01)
    q, dq = np.array([0.5, 1.0]), np.array([1.0, -1.0])
    z = np.zeros(2)
    ct.update(q, dq, np.array(robot.tool_position(q)), np.array(robot.tool_velocity(q, dq)), z)
    ct0.update(q, dq, np.array(robot.tool_position(q)), np.array(robot.tool_velocity(q, dq)), z)
    expected = np.array(robot.viscous_nms_per_rad) * dq + np.array(robot.coulomb_nm) * np.tanh(
        dq / 0.01
    )
    np.testing.assert_allclose(ct.tau_nm - ct0.tau_nm, expected, rtol=1e-9)


def test_saturation_clamps_and_flags() -> None:
    robot = load_robot(CFG)
    ct = ComputedTorque(robot.model, robot.tool_frame_id, 2500.0, 100.0, (2.0, 1.0))
    q, dq = np.array([0.3, 1.2]), np.zeros(2)
    x = np.array(robot.tool_position(q))
    status = ct.update(q, dq, x + 0.05, np.zeros(2), np.zeros(2))
    assert status & CtStatus.SATURATED
    assert max(abs(ct.tau_nm[0]) / 2.0, abs(ct.tau_nm[1]) / 1.0) == pytest.approx(1.0)
    assert abs(ct.tau_nm[0]) <= 2.0 and abs(ct.tau_nm[1]) <= 1.0


def test_singular_arm_commands_no_task_acceleration() -> None:
    robot = load_robot(CFG)
    ct = ComputedTorque(robot.model, robot.tool_frame_id, 2500.0, 100.0, (18.0, 9.0))
    status = ct.update(
        np.array([0.2, 0.0]), np.zeros(2), np.array([0.7, 0.1]), np.zeros(2), np.zeros(2)
    )
    assert status & CtStatus.SINGULAR
    assert np.all(np.isfinite(ct.tau_nm))


def _envelope(cfg: SeekerConfig, accel: float) -> object:
    robot = load_robot(cfg)
    path = path_from_config(cfg.path)
    prof = plan("optimal", cfg.path.search_length_m, accel)
    p, t, k = np.zeros(2), np.zeros(2), np.zeros(2)

    def sample(s: float) -> tuple[float, float, float, float, float, float]:
        path.eval(s, p, t, k)
        return float(p[0]), float(p[1]), float(t[0]), float(t[1]), float(k[0]), float(k[1])

    return torque_envelope(
        robot.model,
        robot.tool_frame_id,
        lambda x, y: robot.ik(x, y, 1),
        sample,
        path.length_m,
        prof.peak_speed_mps,
        accel,
        robot.max_torque_nm,
        cfg.arm.max_joint_speed_rad_s,
        fraction=0.8,
    )


def test_envelope_of_the_default_path_fits() -> None:
    rep = _envelope(CFG, 2.0)
    assert 0.0 < max(rep.worst_ratio) < 0.8  # type: ignore[attr-defined]


def test_envelope_refuses_an_acceleration_the_torques_cannot_give() -> None:
    with pytest.raises(TrialError, match=r"lower path\.accel_mps2"):
        _envelope(CFG, 60.0)


def test_envelope_refuses_an_unreachable_path() -> None:
    cfg = SeekerConfig(path=PathConfig(start_m=(-0.5, 0.9), end_m=(0.5, 0.9)))
    with pytest.raises(TrialError, match="outside"):
        _envelope(cfg, 2.0)
