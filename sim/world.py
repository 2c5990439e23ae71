"""The layout of the simulated dining table, in one place.

Robot base frame at the origin, table top at z = 0, the person across the table on the +x side.
All lengths in metres, angles in radians, quaternions (x, y, z, w).

``taught_poses()`` gives the poses the controller's config needs (home, above the bowl, spoon
calibration, nominal mouth, scene camera); ``python -m sim.world`` prints them as TOML.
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


def yaw_quaternion(yaw: float) -> FloatArray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


@dataclass(frozen=True)
class TaughtPose:
    position: FloatArray
    quaternion: FloatArray
    joints: FloatArray | None = None  # a joint configuration that reaches it (rad)


@dataclass(frozen=True)
class TaughtBowl:
    """Another bowl the spoon scoops from: the taught poses of its own (config [[poses.bowls]])."""

    name: str
    food: str
    scoop_centre: FloatArray
    above: TaughtPose
    rectangle: tuple[float, float]  # its scoop area, m: smaller than the feeding bowl's in a small bowl
    food_depth: float  # how far the scoop may follow the food down, m


@dataclass(frozen=True)
class TaughtPoses:
    home_joints: FloatArray
    home: TaughtPose
    above_bowl: TaughtPose
    spoon_calibration: TaughtPose
    mouth_nominal: FloatArray
    scene_camera: TaughtPose  # OpenCV optical frame in the base frame
    bowl_scoop_centre: FloatArray  # the default food's surface above the bowl's centre
    scoop_yaw: float  # the demo's spoon heading: the scoop rectangle's long side should lie along it
    bowls: tuple[TaughtBowl, ...] = ()

    def as_toml(self) -> str:
        def vec(values: FloatArray | None) -> str:
            return "[" + ", ".join(f"{v:.5f}" for v in ([] if values is None else values)) + "]"

        above, calibration = self.above_bowl, self.spoon_calibration
        lines = [
            "# Generated by `python -m sim.world`: the sim's layout.",
            "# Base frame, metres, radians, quaternions (x, y, z, w).",
            "[poses]",
            f"home_joints = {vec(self.home_joints)}",
            f"home = {vec(self.home.position)}  # level, transit orientation (identity)",
            f"bowl_scoop_center = {vec(self.bowl_scoop_centre)}  # rice surface at the bowl's centre",
            f"scoop_rectangle_yaw = {self.scoop_yaw:.5f}  # long side along the demo's drag",
            f"above_bowl = {vec(above.position)}",
            f"above_bowl_quaternion = {vec(above.quaternion)}  # level, at the scoop's yaw",
            f"above_bowl_joints = {vec(above.joints)}",
            f"spoon_calibration = {vec(calibration.position)}",
            f"spoon_calibration_quaternion = {vec(calibration.quaternion)}  # level, pointing +y",
            f"spoon_calibration_joints = {vec(calibration.joints)}",
            f"delivery_fallback = {vec(self.mouth_nominal)}  # the nominal mouth",
            "",
        ]
        for bowl in self.bowls:
            lines += [
                "[[poses.bowls]]",
                f'name = "{bowl.name}"',
                f'food = "{bowl.food}"',
                f"scoop_center = {vec(bowl.scoop_centre)}",
                f"scoop_rectangle_m = {vec(np.array(bowl.rectangle))}",
                f"food_depth_m = {bowl.food_depth:.5f}",
                f"above = {vec(bowl.above.position)}",
                f"above_quaternion = {vec(bowl.above.quaternion)}",
                f"above_joints = {vec(bowl.above.joints)}",
                "",
            ]
        lines += [
            "[scene_camera]  # OpenCV optical frame (x right, y down, z forward)",
            f"position = {vec(self.scene_camera.position)}",
            f"quaternion = {vec(self.scene_camera.quaternion)}",
            "",
        ]
        return "\n".join(lines)


# Elbow-up, wrist-forward configuration near the home pose; seeds IK so every pose comes out in the
# same branch (the gradient planner then never has to flip the wrist between taught poses).
IK_SEED = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785])


def taught_poses() -> TaughtPoses:
    """The taught poses of this layout, each with a joint configuration found by IK."""
    from sim.ik import solve_pose  # kinematics needs a PyBullet client; only load it on demand
    from sim.kinematics import shared_kinematics

    kinematics = shared_kinematics()

    def reach(position: FloatArray, quaternion: FloatArray) -> TaughtPose:
        target = pose_matrix(position, quaternion)
        q = solve_pose(kinematics, target, IK_SEED)
        return TaughtPose(np.asarray(position, float), np.asarray(quaternion, float), q)

    from sim.food import FOOD_PROFILES, settled_positions
    from sim.scoop_demo import food_surface_height

    rice = FOOD_PROFILES["rice"]
    surface = food_surface_height(settled_positions(rice, rice.count, 0), BOWL_CENTRE[:2], rice.grain_radius)
    home = reach(HOME_TOOL_POSITION, LEVEL_QUATERNION)
    above = reach(BOWL_CENTRE + np.array([0.0, 0.0, ABOVE_BOWL_HEIGHT]), yaw_quaternion(SCOOP_YAW))
    calibration = reach(CALIBRATION_TOOL_POSITION, yaw_quaternion(CALIBRATION_YAW))
    camera = look_at_pose(SCENE_CAMERA_EYE, SCENE_CAMERA_TARGET)
    peas = FOOD_PROFILES[SECOND_BOWL_FOOD]
    second = np.asarray(SECOND_BOWL.centre)
    pea_bed = settled_positions(peas, peas.count, 0, bowl=SECOND_BOWL)  # the pile sim/objects.py creates
    pea_surface = food_surface_height(pea_bed, second[:2], peas.grain_radius)
    second_bowl = TaughtBowl(
        name=SECOND_BOWL_NAME,
        food=SECOND_BOWL_FOOD,
        scoop_centre=np.array([second[0], second[1], pea_surface - PEA_SCOOP_DEPTH]),
        above=reach(second + np.array([0.0, 0.0, ABOVE_BOWL_HEIGHT]), yaw_quaternion(SECOND_BOWL_SCOOP_YAW)),
        # The pea bed is a mound 6 cm across: off its top by more than a centimetre the spoon passes over
        # the peas (measured: no pea in 5 of 6 scoops 1 cm off the centre).
        rectangle=(0.016, 0.01),
        food_depth=0.008,  # one pea
    )
    return TaughtPoses(
        home_joints=home.joints if home.joints is not None else IK_SEED,
        home=home,
        above_bowl=above,
        spoon_calibration=calibration,
        mouth_nominal=MOUTH_NOMINAL.copy(),
        scene_camera=TaughtPose(camera[:3, 3].copy(), matrix_quaternion(camera[:3, :3])),
        bowl_scoop_centre=np.array([BOWL_CENTRE[0], BOWL_CENTRE[1], surface]),
        scoop_yaw=SCOOP_YAW,
        bowls=(second_bowl,),
    )


def pose_matrix(position: FloatArray, quaternion: FloatArray) -> FloatArray:
    x, y, z, w = (float(v) for v in quaternion)
    pose = np.eye(4)
    pose[:3, :3] = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    pose[:3, 3] = position
    return pose


def matrix_quaternion(rotation: FloatArray) -> FloatArray:
    """Quaternion (x, y, z, w) of a rotation matrix, w >= 0."""
    m = np.asarray(rotation, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    quat = np.array(q)
    quat /= np.linalg.norm(quat)
    return -quat if quat[3] < 0 else quat


if __name__ == "__main__":
    print(taught_poses().as_toml())
