"""The identification run on the controller's side: plan the excitation from a configuration.

:func:`plan_identification` does everything that can refuse an identification before any
torque is commanded (:class:`~drivers.errors.TrialError`, one line with the numbers): the
start pose (the path's start, where a trial starts), the base parameters of the arm's
model, the Fourier excitation optimised for the condition number of the base regressor and
scaled into the configured joint, speed and torque limits with the ``[identify]`` margins,
checked at every control period, and refused when even the best excitation inside the
limits identifies the model poorly (condition number above ``identify.max_condition``).
It returns the :class:`~control.joint_reference.JointReference` the existing control loop
tracks (:func:`control.trial.loop_for`) and the box its tool motion covers (the workspace
limit). The numerics are :mod:`control.identification` and
:mod:`control.excitation_design`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control.excitation_design import (
    ExcitationCheck,
    ExcitationDesign,
    ExcitationLimits,
    check_excitation,
    design_excitation,
)
from control.identification import BaseParameters, base_parameters
from control.joint_reference import JointReference, task_space_table
from control.path_setup import path_from_config
from control.trial import torque_limits_nm
from drivers.config import SeekerConfig
from drivers.errors import TrialError
from drivers.robot import Robot
from planner.path_returns import StraightReturn

#: the label of the excitation in the log and the MCAP metadata
EXCITATION_LABEL = "identification excitation"


@dataclass(frozen=True)
class IdentificationPlan:
    """A validated excitation: design, check, base parameters and the reference to track."""

    design: ExcitationDesign
    check: ExcitationCheck
    base: BaseParameters
    limits: ExcitationLimits
    start_q_rad: tuple[float, float]
    start_xy_m: tuple[float, float]
    reference: JointReference
    motion_box_m: tuple[float, float, float, float]

    @property
    def duration_s(self) -> float:
        return self.design.excitation.duration_s


def excitation_limits(cfg: SeekerConfig) -> ExcitationLimits:
    """The limits of ``cfg`` with the ``[identify]`` margins."""
    idf = cfg.identify
    return ExcitationLimits(
        joint_limits_rad=cfg.arm.joint_limits_rad,
        max_speed_rad_s=cfg.arm.max_joint_speed_rad_s,
        max_torque_nm=torque_limits_nm(cfg),
        position_margin_rad=idf.position_margin_rad,
        speed_fraction=idf.speed_fraction,
        torque_fraction=idf.torque_fraction,
        elbow_sign=cfg.arm.elbow_sign,
        elbow_min_rad=idf.elbow_min_rad,
    )


def start_pose(cfg: SeekerConfig, robot: Robot) -> tuple[tuple[float, float], tuple[float, float]]:
    """(q [rad], tool (x, y) [m]) at the path's start: where a trial starts."""
    path = path_from_config(cfg)
    p, t, k = np.zeros(2), np.zeros(2), np.zeros(2)
    path.eval(0.0, p, t, k)
    x, y = float(p[0]), float(p[1])
    return robot.ik(x, y, cfg.arm.elbow_sign), (x, y)


def _refuse_room(limits: ExcitationLimits, q0: tuple[float, float]) -> None:
    """TrialError when the start pose leaves no room inside a joint's bounds (margins)."""
    for j, (lo, hi) in enumerate(limits.position_bounds()):
        if not lo < q0[j] < hi:
            name = ("shoulder", "elbow")[j]
            raise TrialError(
                f"the excitation would leave the {name} joint limits at once: the start pose "
                f"q = {q0[j]:.3f} rad is not inside [{lo:.3f}, {hi:.3f}] rad "
                f"(arm.joint_limits_rad[{j}] less identify.position_margin_rad"
                + (", the elbow at least identify.elbow_min_rad bent" if j == 1 else "")
                + "): widen the limits"
            )


_LIMIT_KEYS = {
    "position": ("joint limits", "arm.joint_limits_rad"),
    "speed": ("speed limit", "arm.max_joint_speed_rad_s or identify.speed_fraction"),
    "torque": ("torque limit", "the torque limits or identify.torque_fraction"),
}


def _poor_excitation(condition: float, max_condition: float, check: ExcitationCheck) -> str:
    """One line: an identifying excitation would leave the limit that bounds the best one."""
    _, kind, j = check.worst()
    what, key = _LIMIT_KEYS[kind]
    name = ("shoulder", "elbow")[j]
    if kind == "position":
        key = f"{key}[{j}]"
    return (
        f"an identifying excitation would leave the {name} {what}: the best one inside them "
        f"has condition number {condition:.3g} > identify.max_condition {max_condition:g}; "
        f"widen {key}"
    )


def plan_identification(cfg: SeekerConfig, robot: Robot) -> IdentificationPlan:
    """Design and check the excitation of ``cfg`` (see the module docstring); TrialError in
    one line when it cannot stay inside the limits or would identify poorly."""
    idf = cfg.identify
    period_s = cfg.control.period_ns / 1e9
    q0, xy0 = start_pose(cfg, robot)
    limits = excitation_limits(cfg)
    _refuse_room(limits, q0)
    duration_s = idf.periods / idf.base_frequency_hz
    if duration_s + cfg.control.max_brake_s >= cfg.control.max_trial_s:
        raise TrialError(
            f"the excitation runs {duration_s:g} s (identify.periods / base_frequency_hz), "
            f"longer than control.max_trial_s = {cfg.control.max_trial_s:g} s allows: raise "
            "control.max_trial_s or shorten the excitation"
        )
    smoothing = robot.coulomb_smoothing_rad_s
    base = base_parameters(robot.model, smoothing)
    design = design_excitation(
        robot.model,
        base,
        q0,
        limits,
        smoothing,
        base_frequency_hz=idf.base_frequency_hz,
        harmonics=idf.harmonics,
        periods=idf.periods,
        seed=idf.design_seed,
        evaluations=idf.design_evaluations,
    )
    check = check_excitation(robot.model, design.excitation, limits, smoothing, period_s)
    if not (design.condition <= idf.max_condition):
        raise TrialError(_poor_excitation(design.condition, idf.max_condition, check))
    n = round(design.excitation.duration_s / period_s) + 1
    q, dq, ddq = design.excitation.sample(np.arange(n) * period_s)
    x, v, a = task_space_table(robot.model, robot.tool_frame_id, q, dq, ddq)
    ret = cfg.ret
    reference = JointReference(
        EXCITATION_LABEL,
        x,
        v,
        a,
        period_s,
        StraightReturn(ret.speed_mps, max(cfg.path.accel_mps2, ret.accel_mps2), ret.jerk_mps3),
    )
    if not math.isfinite(float(np.abs(x).max())):
        raise TrialError("the excitation's tool motion is not finite")
    return IdentificationPlan(design, check, base, limits, q0, xy0, reference, reference.box_m())
