"""Reference kinematics of the Franka Panda with a spoon, in pure numpy.

The joint chain is the one in pybullet_data's franka_panda/panda.urdf (origins, axes, the -45 degree
hand mount, the grasp target 0.105 m beyond the hand), with Franka's documented soft joint limits.
It implements the driver protocol's KinematicModel, so the planner can be tested and benchmarked on a
real 7-DOF redundant arm without a simulator; a driver may use it too if its arm is this one.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from feedd.drivers.protocol import JointLimits

FloatArray = NDArray[np.float64]


def _transform(xyz: tuple[float, float, float], roll: float = 0.0, yaw: float = 0.0) -> FloatArray:
    """URDF joint origin: translate, then rotate by rpy (only roll or yaw occur in the Panda chain)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rot_x = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    rot_z = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    t = np.eye(4)
    t[:3, :3] = rot_z @ rot_x
    t[:3, 3] = xyz
    return t


_HALF_PI = math.pi / 2.0
# panda_joint1..7 origins from panda.urdf; every joint turns about its own z axis.
_JOINT_ORIGINS = (
    _transform((0.0, 0.0, 0.333)),
    _transform((0.0, 0.0, 0.0), roll=-_HALF_PI),
    _transform((0.0, -0.316, 0.0), roll=_HALF_PI),
    _transform((0.0825, 0.0, 0.0), roll=_HALF_PI),
    _transform((-0.0825, 0.384, 0.0), roll=-_HALF_PI),
    _transform((0.0, 0.0, 0.0), roll=_HALF_PI),
    _transform((0.088, 0.0, 0.0), roll=_HALF_PI),
)
# panda_link7 -> link8 (flange, 0.107 m) -> hand (-45 degrees) -> grasp target (0.105 m): link 11 in pybullet.
FLANGE_TO_GRASP = (
    _transform((0.0, 0.0, 0.107))
    @ _transform((0.0, 0.0, 0.0), yaw=-math.pi / 4)
    @ _transform((0.0, 0.0, 0.105))
)


def spoon_tool_offset(handle_length: float = 0.12) -> FloatArray:
    """Grasp target -> spoon bowl centre for a spoon held across the fingers' approach axis.

    The handle leaves the hand along hand x; the bowl's up normal is opposite the hand's approach
    axis (a hand pointing down holds the spoon level), so tool = Rx(pi) about hand x, shifted along x.
    """
    offset = _transform((handle_length, 0.0, 0.0), roll=math.pi)
    return offset


# The Panda's usual "ready" posture: hand pointing down, and with spoon_tool_offset() the spoon level
# and pointing along +x (the transit orientation).
PANDA_READY = np.array([0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4])

PANDA_LIMITS = JointLimits(
    lower=np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]),
    upper=np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]),
    max_velocity=np.array([2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100]),
)


class PandaKinematics:
    """KinematicModel of the Panda: tool frame = grasp target composed with ``tool_offset`` (4x4)."""

    def __init__(self, tool_offset: ArrayLike | None = None) -> None:
        offset = spoon_tool_offset() if tool_offset is None else np.asarray(tool_offset, dtype=np.float64)
        self._flange_to_tool = FLANGE_TO_GRASP @ offset

    @property
    def dof(self) -> int:
        return 7

    @property
    def limits(self) -> JointLimits:
        return PANDA_LIMITS

    def _chain(self, q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Joint axes (7x3) and joint origins (7x3) in the base frame, and the 4x4 tool pose."""
        axes = np.empty((7, 3))
        origins = np.empty((7, 3))
        t = np.eye(4)
        for i, (origin, angle) in enumerate(zip(_JOINT_ORIGINS, q, strict=True)):
            t = t @ origin
            axes[i] = t[:3, 2]  # before the joint turns, its axis is the frame's z
            origins[i] = t[:3, 3]
            # Turning about the frame's own z mixes its x and y columns: cheaper than a 4x4 product.
            c, s = math.cos(float(angle)), math.sin(float(angle))
            x_axis = t[:, 0].copy()
            t[:, 0] = c * x_axis + s * t[:, 1]
            t[:, 1] = c * t[:, 1] - s * x_axis
        return axes, origins, t @ self._flange_to_tool

    def tool_pose(self, q: FloatArray) -> FloatArray:
        return self._chain(np.asarray(q, dtype=np.float64))[2]

    def jacobian(self, q: FloatArray) -> FloatArray:
        axes, origins, tool = self._chain(np.asarray(q, dtype=np.float64))
        lever = tool[:3, 3] - origins
        jac = np.empty((6, 7))
        # axis x lever per joint, written out: np.cross costs more than the rest of the Jacobian here.
        jac[0] = axes[:, 1] * lever[:, 2] - axes[:, 2] * lever[:, 1]
        jac[1] = axes[:, 2] * lever[:, 0] - axes[:, 0] * lever[:, 2]
        jac[2] = axes[:, 0] * lever[:, 1] - axes[:, 1] * lever[:, 0]
        jac[3:] = axes.T
        return jac
