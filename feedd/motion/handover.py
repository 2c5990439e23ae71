"""Where the give flow puts the hand: the grasp over an object, and the speech paper's hand-over pose.

The paper's arm, holding the object in front of the person's face, "moves downward for about 300 mm
followed by moving forward until it is 250 mm far from our body". Here the person is the taught
mouth (``poses.delivery_fallback``) looking along ``person_facing``; the body is the vertical plane
through the mouth, across that direction (the chest is behind it: the face is in front of the chest,
so 250 mm from that plane is at least 250 mm from the chest). The carry comes to face height in front
of the person, ``approach_m`` further out than the hand-over distance, goes down, then forward.

Every pose is of the grasp point (between the fingertips), upright (its z up), at a yaw: a motion
steers that point (``FlowContext.motion(..., tool=ToolName.GRASP)``); ``tool_goal`` gives the spoon
frame's pose for it, for a model of the spoon frame. Pure functions of arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from feedd.drivers.protocol import FloatArray
from feedd.motion.rotations import matrix_to_quat

# The grasp point is lowered no closer than this to the table: the fingertip pads reach below it.
MIN_GRASP_ABOVE_TABLE_M = 0.010
# ...and no deeper than this below an object's top: the palm between the fingers is about 4 cm above
# the grasp point, so a tall object (a bottle) is held by its upper part, not pushed into the palm.
MAX_GRASP_DEPTH_M = 0.035
# An object whose footprint is this much longer than wide is gripped across its short side.
ELONGATED_RATIO = 1.5


@dataclass(frozen=True)
class HandoverPath:
    """The grasp point's waypoints from the lift to the person (base frame, m)."""

    face: FloatArray  # in front of the person at mouth height
    lowered: FloatArray  # handover_down_m below it
    handover: FloatArray  # forward, handover_from_body_m from the body


def facing_unit(person_facing: Sequence[float]) -> FloatArray:
    """The horizontal direction the person looks along (toward the robot), unit."""
    f = np.array([float(person_facing[0]), float(person_facing[1]), 0.0])
    norm = float(np.linalg.norm(f))
    if norm < 1e-9:
        raise ValueError("person_facing has no horizontal component")
    return f / norm


def handover_path(
    body_point: ArrayLike,
    person_facing: Sequence[float],
    *,
    down_m: float,
    from_body_m: float,
    approach_m: float = 0.15,
) -> HandoverPath:
    """The paper's hand-over: at face height ``from_body_m + approach_m`` in front of the body, then
    ``down_m`` down, then forward (toward the person) until ``from_body_m`` from the body."""
    if min(down_m, from_body_m, approach_m) < 0:
        raise ValueError("hand-over distances must be >= 0")
    mouth = np.asarray(body_point, dtype=float)
    f = facing_unit(person_facing)
    face = mouth + f * (from_body_m + approach_m)
    lowered = face - np.array([0.0, 0.0, down_m])
    handover = mouth + f * from_body_m
    handover[2] = lowered[2]
    return HandoverPath(face, lowered, handover)


def distance_from_body(point: ArrayLike, body_point: ArrayLike, person_facing: Sequence[float]) -> float:
    """m from the body plane (through ``body_point``, across ``person_facing``), toward the robot."""
    return float(
        (np.asarray(point, dtype=float) - np.asarray(body_point, dtype=float)) @ facing_unit(person_facing)
    )


def upright(yaw: float) -> FloatArray:
    """The grasp frame upright (z up), turned by ``yaw`` about z."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_of(rotation: ArrayLike) -> float:
    """The heading of a frame's x axis in the horizontal plane."""
    r = np.asarray(rotation, dtype=float)
    return math.atan2(float(r[1, 0]), float(r[0, 0]))


def tool_goal(
    grasp_position: ArrayLike, grasp_rotation: ArrayLike, grasp_offset: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """The tool frame's goal (position, quaternion x y z w) that puts the grasp point at this pose:
    T_tool = T_grasp · offset⁻¹, the offset being the grasp frame in the tool frame."""
    grasp = np.eye(4)
    grasp[:3, :3] = np.asarray(grasp_rotation, dtype=float)
    grasp[:3, 3] = np.asarray(grasp_position, dtype=float)
    tool = grasp @ np.linalg.inv(np.asarray(grasp_offset, dtype=float))
    return tool[:3, 3].copy(), matrix_to_quat(tool[:3, :3])


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def grasp_yaw(preferred_yaw: float, *, long_axis: ArrayLike | None = None, elongated: bool = False) -> float:
    """The wrist yaw for a top grasp: the fingers travel along the grasp frame's y, so an elongated
    object's long side goes along its x (they close across the short side); anything else is gripped
    at ``preferred_yaw`` (the home wrist: the least turning). Of an axis's two headings, the one
    nearer ``preferred_yaw``."""
    if not elongated or long_axis is None:
        return _wrap(preferred_yaw)
    axis = np.asarray(long_axis, dtype=float)
    base = math.atan2(float(axis[1]), float(axis[0]))
    return min((_wrap(base), _wrap(base + math.pi)), key=lambda c: abs(_wrap(c - preferred_yaw)))


def azimuth(point: ArrayLike) -> float:
    """The heading of a point seen from the base's axis (rad)."""
    p = np.asarray(point, dtype=float)
    return math.atan2(float(p[1]), float(p[0]))


def turned_yaw(yaw: float, at: ArrayLike, to: ArrayLike) -> float:
    """The yaw that keeps the wrist as it is relative to the arm when the hand goes from ``at`` to
    ``to``: the arm swings about the base, and the hand with it (the last joint stays where it was;
    holding one world heading across the table would wind it into its limit)."""
    return _wrap(yaw + azimuth(to) - azimuth(at))


def transit(
    start: ArrayLike, end: ArrayLike, *, height: float, min_radius: float, max_step_rad: float = 0.5
) -> list[FloatArray]:
    """Waypoints from ``start`` to above ``end``: up to ``height``, then round the base on an arc (a
    straight line across the table can pass the base, where the arm cannot go, and a long straight
    move swings the wrist) no nearer than ``min_radius``, ending over ``end`` at ``height``."""
    a, b = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    points: list[FloatArray] = []
    if a[2] < height - 1e-3:
        points.append(np.array([a[0], a[1], height]))
    a0, a1 = azimuth(a), azimuth(b)
    turn = _wrap(a1 - a0)
    r0, r1 = max(math.hypot(a[0], a[1]), min_radius), max(math.hypot(b[0], b[1]), min_radius)
    steps = max(1, math.ceil(abs(turn) / max_step_rad))
    for k in range(1, steps + 1):
        angle, radius = a0 + turn * k / steps, r0 + (r1 - r0) * k / steps
        points.append(np.array([radius * math.cos(angle), radius * math.sin(angle), height]))
    points[-1] = np.array([b[0], b[1], height])
    return points


@dataclass(frozen=True)
class PickPoints:
    above: FloatArray  # over the object, clear of it
    grasp: FloatArray  # at the segmentation centroid (raised off the table for a flat object)
    lifted: FloatArray  # lifted off the table after the grasp


def pick_points(
    centroid: ArrayLike, height: float, *, lift_m: float, clearance_m: float = 0.06
) -> PickPoints:
    """The grasp point's way down to an object and up again. ``centroid``: the centre of its bounding
    volume (so its bottom is ``height / 2`` below); ``clearance_m``: the fingertips above its top. The
    grasp is at the centroid, raised where the fingers cannot reach it (off the table, into the palm)."""
    centre = np.asarray(centroid, dtype=float)
    table = centre[2] - height / 2
    grasp = centre.copy()
    grasp[2] = max(centre[2], table + height - MAX_GRASP_DEPTH_M, table + MIN_GRASP_ABOVE_TABLE_M)
    above = grasp.copy()
    above[2] = table + height + clearance_m
    lifted = grasp.copy()
    lifted[2] = grasp[2] + lift_m
    return PickPoints(above, grasp, lifted)


def put_back_points(
    place: ArrayLike, height: float, *, clearance_m: float = 0.06
) -> tuple[FloatArray, FloatArray]:
    """Over the object's place, and down to where its bottom rests on the table again (the grasp
    point as it was at the grasp)."""
    points = pick_points(place, height, lift_m=0.0, clearance_m=clearance_m)
    return points.above, points.grasp
