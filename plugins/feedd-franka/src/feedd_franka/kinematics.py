"""Pure Panda kinematics in numpy: forward kinematics and the geometric Jacobian of the spoon frame.

The chain is the Panda's URDF (the joint origins Franka publishes, as in pybullet_data's panda.urdf):
seven revolute joints about their local z, the flange 0.107 m past joint 7, the hand turned -45
degrees about the flange's z. The spoon frame is a fixed offset from the hand (the spoon mount, a
setting). Thread-safe: no state, no I/O.
"""

from __future__ import annotations

import math

import numpy as np
from feedd.drivers.protocol import FloatArray, JointLimits
from feedd.motion.rotations import rpy_matrix

DOF = 7
_HALF_PI = math.pi / 2
# (xyz, rpy) of each arm joint's origin in its parent link (panda.urdf).
_JOINT_ORIGINS: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = (
    ((0.0, 0.0, 0.333), (0.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (-_HALF_PI, 0.0, 0.0)),
    ((0.0, -0.316, 0.0), (_HALF_PI, 0.0, 0.0)),
    ((0.0825, 0.0, 0.0), (_HALF_PI, 0.0, 0.0)),
    ((-0.0825, 0.384, 0.0), (-_HALF_PI, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (_HALF_PI, 0.0, 0.0)),
    ((0.088, 0.0, 0.0), (_HALF_PI, 0.0, 0.0)),
)
FLANGE_OFFSET = 0.107  # m, joint 7 to the flange along its z
HAND_YAW = -math.pi / 4  # the hand on the flange

# The robot's own joint limits (Franka's datasheet for the Panda): the plugin's box must lie inside.
HARDWARE_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
HARDWARE_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
HARDWARE_MAX_VELOCITY = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])


def pose(xyz: tuple[float, float, float] | FloatArray, rotation: FloatArray) -> FloatArray:
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = xyz
    return out


def _rot_z(angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    out = np.eye(4)
    out[:2, :2] = [[c, -s], [s, c]]
    return out


_ORIGINS = tuple(pose(xyz, rpy_matrix(*rpy)) for xyz, rpy in _JOINT_ORIGINS)
FLANGE_TO_HAND = pose((0.0, 0.0, FLANGE_OFFSET), np.eye(3)) @ _rot_z(HAND_YAW)


class PandaKinematics:
    """KinematicModel of the Panda with the spoon frame ``hand_to_spoon`` (4x4, in the hand frame)."""

    def __init__(self, hand_to_spoon: FloatArray, limits: JointLimits) -> None:
        self._hand_to_spoon = np.array(hand_to_spoon, dtype=float)
        self._limits = limits

    @property
    def dof(self) -> int:
        return DOF

    @property
    def limits(self) -> JointLimits:
        return self._limits

    def _frames(self, q: FloatArray) -> tuple[list[FloatArray], FloatArray]:
        arr = np.asarray(q, dtype=float)
        if arr.shape != (DOF,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"expected {DOF} finite joint angles, got {arr!r}")
        joints = []
        current = np.eye(4)
        for origin, angle in zip(_ORIGINS, arr, strict=True):
            current = current @ origin  # the joint's frame: it turns about this frame's z
            joints.append(current)
            current = current @ _rot_z(float(angle))
        return joints, current @ FLANGE_TO_HAND @ self._hand_to_spoon

    def hand_pose(self, q: FloatArray) -> FloatArray:
        return self.tool_pose(q) @ np.linalg.inv(self._hand_to_spoon)

    def tool_pose(self, q: FloatArray) -> FloatArray:
        return self._frames(q)[1]

    def jacobian(self, q: FloatArray) -> FloatArray:
        joints, tool = self._frames(q)
        point = tool[:3, 3]
        jac = np.zeros((6, DOF))
        for i, frame in enumerate(joints):
            axis = frame[:3, 2]
            jac[:3, i] = np.cross(axis, point - frame[:3, 3])
            jac[3:, i] = axis
        return jac
