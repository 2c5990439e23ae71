"""The kinematics of another tool point on the same hand: the spoon frame moved by a fixed offset.

A motion steers "the tool point" of the model it is given; to steer the cup's rim or the grasp point,
it is given ``with_tool(kin, frame)``. Pure and thread-safe as the model it wraps.
"""

from __future__ import annotations

import numpy as np

from feedd.drivers.protocol import FloatArray, JointLimits, KinematicModel, ToolFrame


def _skew(v: FloatArray) -> FloatArray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


class OffsetTool:
    """A KinematicModel whose tool frame is ``base``'s tool frame composed with ``offset``."""

    def __init__(self, base: KinematicModel, offset: FloatArray) -> None:
        arr = np.asarray(offset, dtype=float)
        if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
            raise ValueError("a tool offset is a finite 4x4 transform")
        self.base = base
        self.offset = arr

    @property
    def dof(self) -> int:
        return self.base.dof

    @property
    def limits(self) -> JointLimits:
        return self.base.limits

    def tool_pose(self, q: FloatArray) -> FloatArray:
        result: FloatArray = self.base.tool_pose(q) @ self.offset
        return result

    def jacobian(self, q: FloatArray) -> FloatArray:
        # Same angular velocity; the point moves as v + w x r with r the offset in the base frame.
        rotation = self.base.tool_pose(q)[:3, :3]
        r = rotation @ self.offset[:3, 3]
        j = np.array(self.base.jacobian(q), dtype=float)
        j[:3, :] = j[:3, :] - _skew(r) @ j[3:, :]
        return j


def with_tool(kin: KinematicModel, frame: ToolFrame | None) -> KinematicModel:
    """The model of ``frame``'s point (``kin`` itself for None or the spoon frame's identity offset)."""
    if frame is None or np.allclose(frame.offset, np.eye(4)):
        return kin
    return OffsetTool(kin, frame.offset)


def turned_half(frame: ToolFrame, grasp: ToolFrame) -> ToolFrame:
    """``frame`` for the same object held with the hand turned half a turn about its approach axis
    (``grasp``'s z, through the grasp point): a parallel gripper holds a round cup either way, and the
    turn moves the wrist's last joint by half a turn."""
    half_turn = np.diag([-1.0, -1.0, 1.0, 1.0])
    g = np.asarray(grasp.offset, dtype=float)
    turned: FloatArray = g @ half_turn @ np.linalg.inv(g) @ np.asarray(frame.offset, dtype=float)
    return ToolFrame(frame.name, turned)


def round_the_cup(frame: ToolFrame, grasp: ToolFrame, degrees: float) -> ToolFrame:
    """``frame`` (a rim point, z up the cup's axis, x out to the rim) moved ``degrees`` round the rim,
    counter-clockwise about its own z (seen from above when the cup is upright), about the cup's axis:
    the line along ``frame``'s z through ``grasp``'s point (the fingers hold the cup across its axis).
    A round cup can be drunk from any point of its rim, and which one goes to the lips sets how the
    hand is turned at the face. Radius and height over the grasp point are kept."""
    f = np.asarray(frame.offset, dtype=float)
    axis_point = (np.linalg.inv(f) @ np.append(np.asarray(grasp.offset, dtype=float)[:3, 3], 1.0))[:3]
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    turn = np.eye(4)
    turn[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    to_axis, from_axis = np.eye(4), np.eye(4)
    to_axis[:3, 3], from_axis[:3, 3] = axis_point, -axis_point
    moved: FloatArray = f @ to_axis @ turn @ from_axis
    return ToolFrame(frame.name, moved)
