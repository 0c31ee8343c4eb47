"""The seeker arm as one Pinocchio model, shared by the controller and the simulator.

:func:`load_robot` reads the URDF named by the configuration (the packaged
``drivers/data/seeker_arm.urdf`` by default), writes the motors' rotor inertia
(``ArmConfig.armature_kgm2``) into ``model.armature`` and optionally perturbs the model
(``mass_scale`` scales every link's mass and rotational inertia; ``friction_scale`` scales
the URDF's viscous ``damping`` and Coulomb ``friction``) so the simulator can be "wrong" in
a known way while the controller loads the nominal arm.

Conventions (SI units throughout):

- joint angles ``q`` [rad], speeds ``dq`` [rad/s], joint torques ``tau`` [N·m]; the tool
  position is the origin of the tool frame (``ArmConfig.tool_frame``, the sensor axis) in
  the base frame [m];
- drive units as in :class:`drivers.config.DriveConfig`: position 0x6064 [counts],
  velocity 0x606C [counts/s], torque 0x6071/0x6077 [per mille of rated torque 0x6076]:
  the conversions are :mod:`drivers.units` (one module for the controller and the
  simulator; the functions are re-exported here).

The unit conversions are plain arithmetic (no allocation) and safe inside the 1 kHz cycle;
:func:`load_robot` and :meth:`Robot.ik` raise (configuration/trial time only).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from drivers.config import DriveConfig, SeekerConfig
from drivers.errors import ConfigError, TrialError

__all__ = ["Robot", "UnreachableError", "apply_model", "load_robot"]


class UnreachableError(TrialError):
    """A task-space point lies outside the arm's workspace or its joint limits."""


# --------------------------------------------------------------------------- the arm


class Robot:
    """The loaded arm: Pinocchio model and data, tool frame, link lengths, drive conversions.

    ``model`` and ``data`` belong to the caller that loaded the robot (one Robot per thread);
    Pinocchio algorithms (``pin.crba``, ``pin.nonLinearEffects``, ``pin.aba``,
    ``pin.computeFrameJacobian``...) are called on them directly. Note that ``pin.crba``
    fills only the upper triangle of ``data.M``; :meth:`mass_matrix` returns it symmetric.
    """

    def __init__(
        self,
        model: pin.Model,
        tool_frame_id: int,
        link_lengths_m: tuple[float, float],
        drives: tuple[DriveConfig, DriveConfig],
        coulomb_smoothing_rad_s: float,
    ) -> None:
        self.model = model
        self.data = model.createData()
        self.tool_frame_id = tool_frame_id
        self.link_lengths_m = link_lengths_m
        self.drives = drives
        #: viscous friction per joint [N·m·s/rad] (URDF damping, times friction_scale)
        self.viscous_nms_per_rad: tuple[float, float] = (
            float(model.damping[0]),
            float(model.damping[1]),
        )
        #: Coulomb friction per joint [N·m] (URDF friction, times friction_scale)
        self.coulomb_nm: tuple[float, float] = (float(model.friction[0]), float(model.friction[1]))
        #: speed scale of the simulator's smooth Coulomb model tanh(dq / this) [rad/s]
        self.coulomb_smoothing_rad_s = coulomb_smoothing_rad_s
        #: peak joint torques (URDF effort limits) [N·m]
        self.max_torque_nm: tuple[float, float] = (
            float(model.effortLimit[0]),
            float(model.effortLimit[1]),
        )
        #: joint position limits [rad] as ((lower1, upper1), (lower2, upper2))
        self.joint_limits_rad: tuple[tuple[float, float], tuple[float, float]] = (
            (float(model.lowerPositionLimit[0]), float(model.upperPositionLimit[0])),
            (float(model.lowerPositionLimit[1]), float(model.upperPositionLimit[1])),
        )

    # ---- kinematics

    def tool_position(self, q: np.ndarray | tuple[float, float]) -> tuple[float, float]:
        """Tool (sensor axis) position (x, y) [m] in the base frame at joint angles q [rad]."""
        l1, l2 = self.link_lengths_m
        q1 = float(q[0])
        q12 = q1 + float(q[1])
        return (l1 * math.cos(q1) + l2 * math.cos(q12), l1 * math.sin(q1) + l2 * math.sin(q12))

    def tool_velocity(
        self, q: np.ndarray | tuple[float, float], dq: np.ndarray | tuple[float, float]
    ) -> tuple[float, float]:
        """Tool velocity (vx, vy) [m/s] at joint angles q [rad] and speeds dq [rad/s]."""
        l1, l2 = self.link_lengths_m
        q1 = float(q[0])
        q12 = q1 + float(q[1])
        w1 = float(dq[0])
        w12 = w1 + float(dq[1])
        return (
            -l1 * math.sin(q1) * w1 - l2 * math.sin(q12) * w12,
            l1 * math.cos(q1) * w1 + l2 * math.cos(q12) * w12,
        )

    def ik(self, x_m: float, y_m: float, elbow_sign: int = 1) -> tuple[float, float]:
        """Joint angles (q1, q2) [rad] that put the tool at (x, y) [m].

        elbow_sign +1 or -1 picks the branch (sign of q2). Raises :class:`UnreachableError`
        when the point is outside the annulus |l1 - l2| <= r <= l1 + l2 or the solution
        violates the joint limits.
        """
        if elbow_sign not in (1, -1):
            raise ConfigError("elbow_sign", elbow_sign, "+1 or -1")
        l1, l2 = self.link_lengths_m
        r2 = x_m * x_m + y_m * y_m
        c2 = (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        if not -1.0 <= c2 <= 1.0:
            raise UnreachableError(
                f"point ({x_m:.4f}, {y_m:.4f}) m is {math.sqrt(r2):.4f} m from the base: the arm "
                f"reaches {abs(l1 - l2):.3f} .. {l1 + l2:.3f} m; move the point into that annulus"
            )
        q2 = elbow_sign * math.acos(c2)
        q1 = math.atan2(y_m, x_m) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
        q1 = math.atan2(math.sin(q1), math.cos(q1))  # wrap to (-pi, pi]
        for i, qi in enumerate((q1, q2)):
            lo, hi = self.joint_limits_rad[i]
            if not lo <= qi <= hi:
                raise UnreachableError(
                    f"point ({x_m:.4f}, {y_m:.4f}) m needs joint {i + 1} at {qi:.4f} rad, outside "
                    f"its limits [{lo:.3f}, {hi:.3f}] rad; try the other elbow_sign or point"
                )
        return q1, q2

    # ---- dynamics helpers (allocate; not for the 1 kHz path of the controller)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia M(q) [kg·m²], symmetric, including the rotor inertia."""
        pin.crba(self.model, self.data, np.asarray(q, dtype=float))
        m = self.data.M
        return np.triu(m) + np.triu(m, 1).T

    def kinetic_energy(self, q: np.ndarray, dq: np.ndarray) -> float:
        """Kinetic energy 0.5 dqᵀ M(q) dq [J], rotors included (the plane is horizontal)."""
        v = np.asarray(dq, dtype=float)
        return 0.5 * float(v @ self.mass_matrix(q) @ v)


def _scale_inertia(inertia: pin.Inertia, scale: float) -> pin.Inertia:
    return pin.Inertia(inertia.mass * scale, inertia.lever.copy(), inertia.inertia * scale)


def apply_model(model: pin.Model, cfg: SeekerConfig) -> None:
    """Write the configuration's ``[model]`` (identified inertias of the two moving bodies,
    rotor inertia, friction) into ``model``; keys it leaves out keep the loaded values."""
    m = cfg.model
    if m.links is not None:
        for j, link in enumerate(m.links, start=1):
            ixx, iyy, izz, ixy, ixz, iyz = link.inertia_kgm2
            tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
            model.inertias[j] = pin.Inertia(float(link.mass_kg), np.array(link.com_m), tensor)
    if m.armature_kgm2 is not None:
        model.armature = np.array([float(x) for x in m.armature_kgm2])
    if m.viscous_nms_per_rad is not None:
        model.damping = np.array([float(x) for x in m.viscous_nms_per_rad])
    if m.coulomb_nm is not None:
        model.friction = np.array([float(x) for x in m.coulomb_nm])


def load_robot(
    cfg: SeekerConfig,
    *,
    mass_scale: float = 1.0,
    friction_scale: float = 1.0,
    identified: bool = True,
) -> Robot:
    """Load the arm of ``cfg`` (URDF + rotor inertia), optionally perturbed.

    mass_scale > 0 multiplies every link's mass and rotational inertia (not the rotors');
    friction_scale >= 0 multiplies the viscous and Coulomb friction. identified: apply the
    configuration's ``[model]`` (the controller's identified model, :func:`apply_model`);
    the simulator's true arm passes False. Raises ConfigError when
    the file is missing or not a planar two-revolute-joint arm with the configured tool frame.
    """
    if not (mass_scale > 0 and math.isfinite(mass_scale)):
        raise ConfigError("mass_scale", mass_scale, "a positive finite factor (1 = nominal)")
    if not (friction_scale >= 0 and math.isfinite(friction_scale)):
        raise ConfigError(
            "friction_scale", friction_scale, "a non-negative finite factor (1 = nominal)"
        )
    path = cfg.urdf_path()
    if not path.is_file():
        raise ConfigError("arm.urdf", str(path), "an existing URDF file")
    try:
        model = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as exc:
        raise ConfigError("arm.urdf", str(path), f"a valid URDF ({exc})") from None
    if model.nq != 2 or model.nv != 2:
        raise ConfigError("arm.urdf", str(path), f"a two-joint arm (this one has nq = {model.nq})")
    for j in (1, 2):
        if model.joints[j].shortname() != "JointModelRZ":
            raise ConfigError(
                "arm.urdf",
                str(path),
                f"revolute joints about z ({model.names[j]} is {model.joints[j].shortname()})",
            )
    tool = cfg.arm.tool_frame
    if not model.existFrame(tool):
        raise ConfigError(
            "arm.tool_frame", tool, f"a frame of the URDF ({[f.name for f in model.frames]})"
        )
    tool_id = model.getFrameId(tool)
    frame = model.frames[tool_id]
    parent_joint = frame.parentJoint if hasattr(frame, "parentJoint") else frame.parent
    if parent_joint != 2:
        raise ConfigError("arm.tool_frame", tool, "a frame attached to the second (elbow) link")

    armature = cfg.arm.armature_kgm2
    model.armature = np.array([float(armature[0]), float(armature[1])])
    if mass_scale != 1.0:
        for j in range(1, model.njoints):
            model.inertias[j] = _scale_inertia(model.inertias[j], mass_scale)
    if identified:
        apply_model(model, cfg)
    damping = np.array(model.damping, dtype=float) * friction_scale
    coulomb = np.array(model.friction, dtype=float) * friction_scale
    model.damping = damping
    model.friction = coulomb

    l1 = float(np.linalg.norm(model.jointPlacements[2].translation))
    l2 = float(np.linalg.norm(frame.placement.translation))
    if l1 <= 0 or l2 <= 0:
        raise ConfigError("arm.urdf", str(path), f"positive link lengths (got {l1}, {l2} m)")
    return Robot(model, tool_id, (l1, l2), cfg.drives, cfg.arm.coulomb_smoothing_rad_s)
