"""The layout of the simulated dining table, in one place.

Robot base frame at the origin, table top at z = 0, the person across the table on the +x side.
All lengths in metres, angles in radians, quaternions (x, y, z, w).

Only the layout's numbers and shapes live here, so every part of the sim can import it: the poses
the controller is taught on this table are found by IK in sim/taught_poses.py
(``python -m sim.taught_poses`` prints them as TOML).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from feedd.drivers.protocol import FloatArray

PHYSICS_HZ = 240
GRAVITY = 9.81

TABLE_TOP_Z = 0.0
# Table: a light cloth so the spoon camera's calibration sees "the spoon over a light background".
TABLE_X_RANGE = (-0.35, 0.68)
TABLE_Y_RANGE = (-0.80, 0.80)
TABLE_THICKNESS = 0.03
TABLE_RGBA = (0.94, 0.94, 0.91, 1.0)

# Bowl: a static concave mesh, a spherical cap of this inner radius at the rim and depth.
BOWL_CENTRE = np.array([0.45, -0.20, 0.0])
BOWL_INNER_RADIUS = 0.07
BOWL_DEPTH = 0.045
BOWL_WALL = 0.004
BOWL_FLOOR = 0.006  # height of the inner bottom above the table
BOWL_RGBA = (0.78, 0.38, 0.26, 1.0)


@dataclass(frozen=True)
class BowlGeometry:
    """Where a bowl of the feeding bowl's mesh stands and how it is scaled (every length scales)."""

    centre: tuple[float, float, float]  # on the table, at the bowl's axis
    scale: float = 1.0

    @property
    def inner_radius(self) -> float:
        return BOWL_INNER_RADIUS * self.scale

    @property
    def depth(self) -> float:
        return BOWL_DEPTH * self.scale

    @property
    def floor(self) -> float:
        return BOWL_FLOOR * self.scale

    @property
    def rim_height(self) -> float:
        return (BOWL_FLOOR + BOWL_DEPTH) * self.scale


FEEDING_BOWL = BowlGeometry((float(BOWL_CENTRE[0]), float(BOWL_CENTRE[1]), float(BOWL_CENTRE[2])))
# The second bowl (sim/objects.py): 0.7 of the feeding bowl's mesh, 10 cm across inside, on the person's
# left of the table, with peas in it.
SECOND_BOWL = BowlGeometry((0.14, -0.29, 0.0), scale=0.7)
SECOND_BOWL_FOOD = "peas"
SECOND_BOWL_NAME = "bowl of peas"  # what the workspace camera's object table calls it
# Its scoop heading: the spoon points 60 degrees from +x toward +y. Pointing -y (the feeding bowl's
# heading) the Panda cannot reach this close to its base; from 90 degrees on, the hand 15 cm behind
# the spoon (its palm 20 cm across) runs into the cup's stand, and below 50 its fingers touch the apple.
SECOND_BOWL_SCOOP_YAW = math.radians(60.0)
# A pea is 8 mm across: the spoon's floor must pass under the top peas' centres, not skim their tops
# as it does rice grains, so the taught scoop centre is this far under the peas' surface.
PEA_SCOOP_DEPTH = 0.004

# Person: the mouth is where the spoon goes; the head is turned from -x toward the scene camera
# so the face is about 20 degrees off the camera axis (Haar's frontal detector needs that).
MOUTH_NOMINAL = np.array([0.72, 0.10, 0.40])
HEAD_YAW_NOMINAL = -(math.pi - math.radians(26.0))  # head +x axis = face normal, 26 deg toward -y

# Scene RGB-D camera on a post at the robot's right, looking at the face past the arm's path.
SCENE_CAMERA_EYE = np.array([0.35, -0.30, 0.40])
SCENE_CAMERA_TARGET = np.array([0.72, 0.10, 0.43])

# Transit orientation: tool frame = base frame (spoon level, pointing +x toward the person).
LEVEL_QUATERNION = np.array([0.0, 0.0, 0.0, 1.0])
# Home: spoon level 30 cm over the table between the bowl and the person, hand pointing down
# (closer to the base the Panda's elbow runs into its limit).
HOME_TOOL_POSITION = np.array([0.50, 0.05, 0.30])
ABOVE_BOWL_HEIGHT = 0.15  # tool point above the bowl centre
# The spoon scoops pointing -y, across the arm's reach: pointing +x (away from the base) the
# Panda's wrist is close to its limits low over the bowl. Above the bowl it already has this yaw.
SCOOP_YAW = -math.pi / 2
# Spoon level over an empty stretch of table, pointing +y so the camera sees only cloth.
CALIBRATION_TOOL_POSITION = np.array([0.35, 0.30, 0.10])
CALIBRATION_YAW = math.pi / 2


def look_at_pose(eye: FloatArray, target: FloatArray, up: FloatArray | None = None) -> FloatArray:
    """4x4 pose of an OpenCV optical frame (x right, y down, z forward) at ``eye`` looking at ``target``."""
    world_up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=float)
    forward = np.asarray(target, dtype=float) - np.asarray(eye, dtype=float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, world_up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, eye
    return pose


# Elbow-up, wrist-forward configuration near the home pose; seeds IK so every pose comes out in the
# same branch (the gradient planner then never has to flip the wrist between taught poses).
IK_SEED = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785])
