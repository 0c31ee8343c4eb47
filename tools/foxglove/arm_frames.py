"""The arm's frame tree for Foxglove: base → link1 → link2 → sensor, from the Pinocchio model.

The placements come from the arm model the controller and the simulator use
(:func:`drivers.robot.load_robot`): ``pin.forwardKinematics`` gives each joint's placement in
its parent (``data.liMi``), the tool frame's fixed placement in link2 comes from the model's
frames. Nothing here knows the link lengths or writes a rotation by hand.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

from drivers.config import SeekerConfig
from drivers.errors import ConfigError
from drivers.robot import Robot, load_robot

#: Frame names of the Foxglove transform tree (root first).
FRAMES: tuple[str, str, str, str] = ("base", "link1", "link2", "sensor")

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # x, y, z, w


class Transform(NamedTuple):
    """One edge of the frame tree: the child frame's placement in the parent frame."""

    parent: str
    child: str
    translation_m: Vec3
    rotation: Quat


def _split(m: pin.SE3) -> tuple[Vec3, Quat]:
    t = m.translation
    c = pin.Quaternion(m.rotation).coeffs()  # x, y, z, w
    return (float(t[0]), float(t[1]), float(t[2])), (
        float(c[0]),
        float(c[1]),
        float(c[2]),
        float(c[3]),
    )


class ArmFrames:
    """Transforms of the arm's frames at given joint angles (writer side: allocates freely).

    Owns its own ``pin.Data`` (the model is shared read-only with whoever loaded it).
    """

    def __init__(self, robot: Robot) -> None:
        model = robot.model
        frame = model.frames[robot.tool_frame_id]
        if frame.parentJoint != 2:
            raise ConfigError("arm.tool_frame", frame.name, "a frame on the second joint")
        self._model = model
        self._data = model.createData()
        self._q = np.zeros(model.nq)
        self._tool = _split(frame.placement)
        self.elbow_in_link1_m: Vec3 = _split(model.jointPlacements[2])[0]
        self.tool_in_link2_m: Vec3 = self._tool[0]

    @classmethod
    def from_config(cls, cfg: SeekerConfig) -> ArmFrames:
        return cls(load_robot(cfg))

    def transforms(self, q_rad: tuple[float, float]) -> list[Transform]:
        """base→link1, link1→link2, link2→sensor at joint angles q_rad [rad]."""
        self._q[0] = q_rad[0]
        self._q[1] = q_rad[1]
        pin.forwardKinematics(self._model, self._data, self._q)
        j1 = _split(self._data.liMi[1])
        j2 = _split(self._data.liMi[2])
        return [
            Transform(FRAMES[0], FRAMES[1], j1[0], j1[1]),
            Transform(FRAMES[1], FRAMES[2], j2[0], j2[1]),
            Transform(FRAMES[2], FRAMES[3], self._tool[0], self._tool[1]),
        ]
