"""Delivery poses round a mouth: the stand-off, the approach and the retreat, with the spoon level.

The drinking paper first goes to a pose 20 cm in front of the mouth (to keep clear of the person),
then approaches; ADA stops 1-10 cm outside the mouth (the person's "distance to mouth" setting). The
spoon stays level throughout, pointing at the mouth along the approach direction.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from feedd.errors import ConfigError, SafetyFault
from feedd.motion.rotations import level_orientation, matrix_to_quat

FloatArray = NDArray[np.float64]
Pose = tuple[FloatArray, FloatArray]  # tool point (m), quaternion (x, y, z, w)
MouthProvider = Callable[[float], FloatArray | None]
GoalProvider = Callable[[float], Pose | None]

ROBOT_BASE = np.zeros(3)


@dataclass(frozen=True)
class DeliveryGeometry:
    stand_off: float = 0.20  # m in front of the mouth: the drinking paper's collision-free pre-pose
    distance_to_mouth: float = 0.05  # m the spoon stops short of the mouth; the person's setting (ADA)
    # Where the approach comes from: the face's outward normal when known (the spoon then arrives
    # square to the face); otherwise the horizontal line from the mouth toward the robot base.
    face_forward: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if not 0.01 <= self.distance_to_mouth <= 0.10:
            raise ConfigError(f"delivery.distance_to_mouth must be 0.01-0.10 m, got {self.distance_to_mouth}")
        if not self.distance_to_mouth < self.stand_off <= 0.5:
            raise ConfigError(
                f"delivery.stand_off ({self.stand_off} m) must exceed distance_to_mouth and be at most 0.5 m"
            )


def approach_direction(
    mouth: ArrayLike, geometry: DeliveryGeometry | None = None, robot_base: ArrayLike = ROBOT_BASE
) -> FloatArray:
    """Horizontal unit vector from the mouth toward where the spoon comes from (the robot's side)."""
    geometry = geometry or DeliveryGeometry()
    m = np.asarray(mouth, dtype=np.float64)
    if geometry.face_forward is not None:
        direction = np.array([geometry.face_forward[0], geometry.face_forward[1], 0.0])
    else:
        direction = np.asarray(robot_base, dtype=np.float64) - m
        direction[2] = 0.0
    norm = float(np.linalg.norm(direction))
    if norm < 1e-6:
        raise SafetyFault(f"no horizontal approach direction to the mouth at {np.round(m, 3).tolist()} m")
    return direction / norm


def spoon_pointing(direction_to_mouth: ArrayLike) -> FloatArray:
    """Quaternion of a level spoon whose tip (tool x) points along ``direction_to_mouth``."""
    return matrix_to_quat(level_orientation(direction_to_mouth))


def pose_in_front(
    mouth: ArrayLike,
    distance: float,
    geometry: DeliveryGeometry | None = None,
    robot_base: ArrayLike = ROBOT_BASE,
) -> Pose:
    """The level spoon ``distance`` m in front of the mouth along the approach line, pointing at it."""
    m = np.asarray(mouth, dtype=np.float64)
    direction = approach_direction(m, geometry, robot_base)
    return m + distance * direction, spoon_pointing(-direction)


def stand_off_pose(
    mouth: ArrayLike, geometry: DeliveryGeometry | None = None, robot_base: ArrayLike = ROBOT_BASE
) -> Pose:
    geometry = geometry or DeliveryGeometry()
    return pose_in_front(mouth, geometry.stand_off, geometry, robot_base)


def approach_pose(
    mouth: ArrayLike, geometry: DeliveryGeometry | None = None, robot_base: ArrayLike = ROBOT_BASE
) -> Pose:
    geometry = geometry or DeliveryGeometry()
    return pose_in_front(mouth, geometry.distance_to_mouth, geometry, robot_base)


def retreat_pose(
    mouth: ArrayLike, geometry: DeliveryGeometry | None = None, robot_base: ArrayLike = ROBOT_BASE
) -> Pose:
    """Back out along the approach line to the stand-off, spoon level, still facing the mouth."""
    return stand_off_pose(mouth, geometry, robot_base)


def tracking_goal(
    mouth: MouthProvider,
    distance: float,
    geometry: DeliveryGeometry | None = None,
    robot_base: ArrayLike = ROBOT_BASE,
) -> GoalProvider:
    """A goal provider ``distance`` m in front of the latest mouth estimate: it moves with the mouth
    (ADA's open issue: people look down at their phone mid-approach) and is None when the mouth is."""
    if not math.isfinite(distance) or distance < 0.0:
        raise ConfigError(f"delivery distance must be a finite number of metres >= 0, got {distance}")

    def goal(now: float) -> Pose | None:
        estimate = mouth(now)
        if estimate is None:
            return None
        return pose_in_front(estimate, distance, geometry, robot_base)

    return goal


# Where the spoon tilts about: the front lip of the bowl, in the spoon (tool) frame. The sim's spoon
# lip reaches about 2.3 cm ahead of the bowl's centre, 4 mm up (sim/spoon.py).
SPOON_TIP_OFFSET = np.array([0.023, 0.0, 0.004])


def tilted_about_tip(position: ArrayLike, rotation: ArrayLike, angle: float, tip_offset: ArrayLike) -> Pose:
    """The spoon pose ``angle`` rad tipped forward about its tip (the tip stays where it is, the bowl
    rises behind it so the food slides toward the mouth): a rotation about the spoon's own y axis."""
    if not math.isfinite(angle) or not 0.0 <= angle <= math.radians(60.0):
        raise SafetyFault(f"a spoon tilt must be 0-60 degrees, got {math.degrees(angle):.1f}")
    p = np.asarray(position, dtype=np.float64)
    r = np.asarray(rotation, dtype=np.float64)
    tip = np.asarray(tip_offset, dtype=np.float64)
    c, s = math.cos(angle), math.sin(angle)
    about_y = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # maps x to (c, 0, -s): tip down
    tipped = r @ about_y
    tip_world = p + r @ tip
    return tip_world - tipped @ tip, matrix_to_quat(tipped)


def tilt_goal(
    start_position: ArrayLike,
    start_rotation: ArrayLike,
    angle: float,
    rate: float,
    started: float,
    tip_offset: ArrayLike = SPOON_TIP_OFFSET,
) -> GoalProvider:
    """A goal that tips the spoon about its tip at ``rate`` rad/s of clock time up to ``angle``: the
    motion follows it slowly instead of jumping to the end pose."""
    if not math.isfinite(rate) or rate <= 0.0:
        raise SafetyFault(f"a tilt rate must be positive, got {rate}")

    def goal(now: float) -> Pose | None:
        done = min(angle, max(0.0, now - started) * rate)
        return tilted_about_tip(start_position, start_rotation, done, tip_offset)

    return goal
