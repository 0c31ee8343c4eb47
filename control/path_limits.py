"""Configuration-dependent speed limit along a path from the arm: joint speeds and torques.

The planner knows no arm (it imports no Pinocchio); this module composes the arm model
(:mod:`drivers.robot`) with a :class:`planner.paths.Path` into a speed limit v_max(s) [m/s]
that :func:`planner.optimizer.optimize` and :func:`planner.path_plan.plan_path` accept.

At arc length s, with joint angles q(s) from inverse kinematics, u = J⁻¹ t is the joint
velocity per unit path speed and b = J⁻¹ (k − J̇(u)·u) the joint acceleration per unit v²,
so a motion at speed v and tangential acceleration a has q̇ = u·v and q̈ = a·u + v²·b.
The joint torque is then τ = a·α + v²·β + friction(v) with α = M u and β = M b + c(q, u)
(c the Coriolis/centrifugal term). The limit is the largest v with

    |q̇_i| <= q̇max_i   and   |β_i|·v² + viscous_i·|u_i|·v + coulomb_i + |α_i|·A <= τmax_i

for both joints (any tangential acceleration in [−A, A]). A point where the torques cannot
give A even at rest gets limit 0, so the optimizer reports the interval impossible there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from drivers.robot import Robot
from planner.paths import Path

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ArmSpeedLimit:
    """Tabulated arm speed limit along a path (linear interpolation between samples).

    s_m, vmax_mps: the samples; joint_speed_mps and torque_mps: the two limits separately
    (for reports). Callable on an array of arc lengths [m].
    """

    s_m: FloatArray
    vmax_mps: FloatArray
    joint_speed_mps: FloatArray
    torque_mps: FloatArray

    def __call__(self, s_m: FloatArray) -> FloatArray:
        return np.asarray(np.interp(s_m, self.s_m, self.vmax_mps), dtype=float)

    def min_mps(self) -> float:
        return float(np.min(self.vmax_mps))


def _jacobian(robot: Robot, q: tuple[float, float]) -> FloatArray:
    l1, l2 = robot.link_lengths_m
    s1, c1 = math.sin(q[0]), math.cos(q[0])
    s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
    return np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])


def _drift(robot: Robot, q: tuple[float, float], dq: FloatArray) -> FloatArray:
    """J̇(q, q̇)·q̇ [m/s²]: tool acceleration with q̈ = 0."""
    l1, l2 = robot.link_lengths_m
    w1 = float(dq[0])
    w12 = w1 + float(dq[1])
    c1, s1 = math.cos(q[0]), math.sin(q[0])
    c12, s12 = math.cos(q[0] + q[1]), math.sin(q[0] + q[1])
    return np.array(
        [-l1 * c1 * w1 * w1 - l2 * c12 * w12 * w12, -l1 * s1 * w1 * w1 - l2 * s12 * w12 * w12]
    )


def arm_speed_limit(
    robot: Robot,
    path: Path,
    accel_mps2: float,
    max_joint_speed_rad_s: tuple[float, float],
    torque_limits_nm: tuple[float, float],
    elbow_sign: int = 1,
    samples: int = 801,
    margin: float = 0.9,
) -> ArmSpeedLimit:
    """Speed limit [m/s] along ``path`` from the arm's joint speed and torque limits.

    margin scales both limits (0.9: keep 10 % for the feedback terms of the controller).
    Raises the robot's UnreachableError (a TrialError) when a path point is out of reach.
    """
    s_grid = np.linspace(0.0, path.length_m, samples)
    p, t, k = np.empty(2), np.empty(2), np.empty(2)
    v_joint = np.empty(samples)
    v_torque = np.empty(samples)
    zero = np.zeros(2)
    for n, s in enumerate(s_grid):
        path.eval(float(s), p, t, k)
        q = robot.ik(float(p[0]), float(p[1]), elbow_sign)
        qa = np.array(q)
        jac = _jacobian(robot, q)
        u: FloatArray = np.asarray(np.linalg.solve(jac, t), dtype=np.float64)
        b = np.linalg.solve(jac, k - _drift(robot, q, u))
        mass = robot.mass_matrix(qa)
        alpha = mass @ u
        beta = mass @ b + (
            pin.rnea(robot.model, robot.data, qa, u, zero)
            - pin.rnea(robot.model, robot.data, qa, zero, zero)
        )
        vj = math.inf
        vt = math.inf
        for i in range(2):
            if abs(u[i]) > 1e-12:
                vj = min(vj, margin * max_joint_speed_rad_s[i] / abs(u[i]))
            room = margin * torque_limits_nm[i] - robot.coulomb_nm[i] - abs(alpha[i]) * accel_mps2
            if room <= 0.0:
                vt = 0.0
                continue
            qa_ = abs(float(beta[i]))
            qb = robot.viscous_nms_per_rad[i] * abs(float(u[i]))
            if qa_ <= 1e-15:
                vi = room / qb if qb > 0 else math.inf
            else:
                vi = (-qb + math.sqrt(qb * qb + 4.0 * qa_ * room)) / (2.0 * qa_)
            vt = min(vt, vi)
        v_joint[n] = vj
        v_torque[n] = vt
    vmax = np.minimum(v_joint, v_torque)
    # interpolation between samples must not overshoot a dip: use the neighbourhood minimum
    conservative = vmax.copy()
    conservative[1:] = np.minimum(conservative[1:], vmax[:-1])
    conservative[:-1] = np.minimum(conservative[:-1], vmax[1:])
    return ArmSpeedLimit(s_grid, conservative, v_joint, v_torque)
