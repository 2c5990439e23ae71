"""The drinking paper's motions of the cup (Motion Planning), as pure functions and goals.

Carry: the cup stays upright (tool z vertical) while it moves along the straight line from where it is
to its goal, through waypoints every ``drink.waypoint_spacing_m`` (the paper: 2 cm), each one handed to
the planner only when the cup is near the one before. The stand-off is 20 cm in front of the mouth
along the face's normal; the lips pose puts the rim pivot (the drink flow's rim frame: the driver's
``ToolName.CUP_RIM`` moved ``drink.rim_azimuth_deg`` round the cup) just under the lower lip. Tilt: the
rim pivot stays where it is while the cup turns about the horizontal axis through it (the tool y
axis); the hand's path is then a circular orbit about the pivot (``orbit``), sampled densely in time
by ``TiltGoal``. Positive tilt tips the cup's mouth toward the person (tool +x).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from feedd.errors import ConfigError, SafetyFault
from feedd.motion.delivery import DeliveryGeometry, FloatArray, Pose, pose_in_front, spoon_pointing
from feedd.motion.rotations import matrix_to_quat, quat_to_matrix

# Where the rim pivot rests against the face: this far out of the face (the lower lip, not the teeth)
# and this far below the mouth point (the golden-ratio mouth is the middle of the lips).
LIP_OUT_M = 0.008
LIP_DROP_M = 0.012


def carry_waypoints(start: ArrayLike, goal: ArrayLike, spacing: float) -> FloatArray:
    """Points on the segment from ``start`` to ``goal``, ``spacing`` m apart (the last one may be
    closer), the goal last; ``start`` itself is not one of them. Shape (n, 3), n >= 1."""
    if not math.isfinite(spacing) or spacing <= 0.0:
        raise ConfigError(f"waypoint spacing must be a positive number of metres, got {spacing}")
    a = np.asarray(start, dtype=np.float64)
    b = np.asarray(goal, dtype=np.float64)
    length = float(np.linalg.norm(b - a))
    count = max(1, math.ceil(length / spacing - 1e-9))
    distances = np.minimum(np.arange(1, count + 1) * spacing, length)
    direction = (b - a) / length if length > 0.0 else np.zeros(3)
    points: FloatArray = a + distances[:, None] * direction
    points[-1] = b
    return points


class WaypointGoal:
    """A ScheduledGoal (feedd/motion/motion.py) through ``waypoints`` with one orientation: the planner
    is given the next waypoint once the steered point is within ``reach`` of the current one, so the
    cup follows the line (the paper's waypoints for its planner) and never cuts a corner."""

    def __init__(
        self,
        waypoints: ArrayLike,
        quaternion: ArrayLike,
        tool_position: Callable[[], FloatArray],
        reach: float,
    ) -> None:
        self.waypoints = np.asarray(waypoints, dtype=np.float64).reshape(-1, 3)
        if len(self.waypoints) == 0:
            raise ConfigError("a waypoint goal needs at least one waypoint")
        self.quaternion = np.asarray(quaternion, dtype=np.float64)
        self._tool = tool_position
        self.reach = reach
        self.index = 0

    def __call__(self, now: float) -> Pose:
        tool = self._tool()
        last = len(self.waypoints) - 1
        while self.index < last and float(np.linalg.norm(self.waypoints[self.index] - tool)) <= self.reach:
            self.index += 1
        return self.waypoints[self.index].copy(), self.quaternion.copy()

    def progress(self, now: float) -> float:
        return self.index / max(1, len(self.waypoints) - 1)

    def finished(self, now: float) -> bool:
        return self.index == len(self.waypoints) - 1


def horizontal_normal(face_normal: ArrayLike) -> FloatArray:
    """The face's outward normal with its vertical part dropped (the cup arrives level)."""
    n = np.asarray(face_normal, dtype=np.float64).copy()
    n[2] = 0.0
    length = float(np.linalg.norm(n))
    if length < 1e-6:
        raise SafetyFault("the face normal is vertical: no direction to bring the cup from")
    return n / length


def upright_toward(direction: ArrayLike) -> FloatArray:
    """Quaternion of the upright cup with its rim pivot (tool +x) toward ``direction`` (horizontal)."""
    return spoon_pointing(direction)


def standoff_pose(mouth: ArrayLike, face_normal: ArrayLike, standoff: float) -> Pose:
    """The rim pivot ``standoff`` m in front of the mouth along the face normal, the cup upright and
    its pivot toward the face (the paper's collision-free pre-pose)."""
    normal = horizontal_normal(face_normal)
    geometry = DeliveryGeometry(stand_off=standoff, distance_to_mouth=0.01, face_forward=tuple(normal))
    return pose_in_front(mouth, standoff, geometry)


def lips_pose(mouth: ArrayLike, face_normal: ArrayLike) -> Pose:
    """The rim pivot at the lower lip: just out of the face and under the mouth point, cup upright."""
    normal = horizontal_normal(face_normal)
    point = np.asarray(mouth, dtype=np.float64) + LIP_OUT_M * normal - np.array([0.0, 0.0, LIP_DROP_M])
    return point, upright_toward(-normal)


def _tilt_matrix(angle_rad: float) -> FloatArray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def tilted(upright: ArrayLike, angle_deg: float) -> FloatArray:
    """The upright orientation ``upright`` turned ``angle_deg`` about its own y axis: the cup's mouth
    tips toward its +x (the person)."""
    rotation = quat_to_matrix(upright) @ _tilt_matrix(math.radians(angle_deg))
    return matrix_to_quat(rotation)


def tilt_of(rotation: ArrayLike) -> float:
    """Degrees between the cup's axis (tool z) and vertical."""
    z = np.asarray(rotation, dtype=np.float64)[:, 2]
    return math.degrees(math.acos(float(np.clip(z[2], -1.0, 1.0))))


def orbit(pivot: ArrayLike, upright: ArrayLike, pivot_offset: ArrayLike, angles_deg: ArrayLike) -> FloatArray:
    """Where the tool frame's origin (the hand) is at each tilt while the pivot stays put: points on the
    circle about the pivot whose radius is the pivot's lever from the hand (the paper's orbit).

    ``pivot_offset`` is the pivot's 4x4 pose in the tool frame (the ``CUP_RIM`` ToolFrame's offset)."""
    offset = np.asarray(pivot_offset, dtype=np.float64)
    inverse = np.linalg.inv(offset)
    points = []
    for angle in np.asarray(angles_deg, dtype=np.float64).ravel():
        pose = np.eye(4)
        pose[:3, :3] = quat_to_matrix(tilted(upright, float(angle)))
        pose[:3, 3] = np.asarray(pivot, dtype=np.float64)
        points.append((pose @ inverse)[:3, 3])
    return np.array(points).reshape(-1, 3)


@dataclass
class TiltGoal:
    """A ScheduledGoal for the rim pivot's kinematic model: the pivot stays at ``pivot`` while the
    orientation turns from ``start_deg`` to ``end_deg`` at ``speed_dps`` (dense in time, so the
    planner's steps stay on the orbit). The clock starts at the first call."""

    pivot: FloatArray
    upright: FloatArray
    start_deg: float
    end_deg: float
    speed_dps: float
    _t0: float | None = None

    def __post_init__(self) -> None:
        if not math.isfinite(self.speed_dps) or self.speed_dps <= 0.0:
            raise ConfigError(f"tilt speed must be a positive number of degrees/s, got {self.speed_dps}")

    @property
    def duration(self) -> float:
        return abs(self.end_deg - self.start_deg) / self.speed_dps

    def angle(self, now: float) -> float:
        if self._t0 is None:
            self._t0 = now
        if self.duration <= 0.0:
            return self.end_deg
        fraction = min(1.0, max(0.0, (now - self._t0) / self.duration))
        return self.start_deg + fraction * (self.end_deg - self.start_deg)

    def __call__(self, now: float) -> Pose:
        return self.pivot.copy(), tilted(self.upright, self.angle(now))

    def progress(self, now: float) -> float:
        if self._t0 is None or self.duration <= 0.0:
            return 0.0 if self._t0 is None else 1.0
        return min(1.0, (now - self._t0) / self.duration)

    def finished(self, now: float) -> bool:
        return self._t0 is not None and now - self._t0 >= self.duration
