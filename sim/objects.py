"""The things on the table besides the feeding bowl: what the speech paper's person asks for.

A medicine jar with a blue cover, a red jar, a bottle, a thermometer, an apple, a piece of bread and
a second (smaller) bowl of green peas, on the person's left of the table (-y: the person faces -x,
so their right is +y), beside the robot's base within the Panda's reach (at most 0.7 m), clear of
the spoon's path from the bowl to the mouth and out of the spoon camera's view, both at its
calibration pose (+y: the Otsu mask wants bare cloth) and above the bowl (it looks along -y).
Simple honest shapes with mass and friction, so the
gripper can grasp them. The scene camera looks at the face and sees none of them; the
workspace camera (``WORKSPACE_CAMERA_EYE``) looks down on them.

The red jar stands on the person's left of the others. Every grasp point is inside the default
safety box (``safety.workspace_min`` y = -0.60), with room for the open fingers between neighbours.

Layouts (``[driver.settings] objects``): ``default``, ``none``, ``two_red_jars`` (a second red jar
on the person's right, for "two red jars: left or right?").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pybullet as pb

from feedd.drivers.protocol import FloatArray
from feedd.motion.rotations import yaw_quat
from sim import world
from sim.food import FOOD_PROFILES, Food
from sim.furniture import create_bowl
from sim.settings import ObjectLayout

Shape = Literal["cylinder", "box", "sphere"]
RGBA = tuple[float, float, float, float]

# Workspace RGB-D camera on a post above the robot's right side, looking down on the objects
# (the speech paper photographs the workspace from a predefined pose). 15 degrees off vertical.
WORKSPACE_CAMERA_EYE = np.array([0.02, -0.25, 0.72])
WORKSPACE_CAMERA_TARGET = np.array([0.02, -0.45, 0.0])

_WHITE: RGBA = (0.95, 0.95, 0.95, 1.0)
_BLUE: RGBA = (0.15, 0.30, 0.85, 1.0)
_RED: RGBA = (0.80, 0.10, 0.10, 1.0)
_DARK_RED: RGBA = (0.62, 0.06, 0.06, 1.0)
_GREEN: RGBA = (0.10, 0.55, 0.20, 1.0)
_GREY: RGBA = (0.50, 0.52, 0.56, 1.0)
_APPLE_RED: RGBA = (0.75, 0.10, 0.14, 1.0)
_BREAD_BROWN: RGBA = (0.62, 0.40, 0.18, 1.0)
_YELLOW: RGBA = (0.92, 0.80, 0.15, 1.0)

SECOND_BOWL_SCALE = world.SECOND_BOWL.scale  # of the feeding bowl's mesh: 10 cm across inside


@dataclass(frozen=True)
class Part:
    """One solid of an object, its centre ``offset`` above the object's base (m)."""

    shape: Shape
    size: tuple[float, ...]  # cylinder (radius, height); box (half x, half y, half z); sphere (radius,)
    rgba: RGBA
    offset: float

    @property
    def height(self) -> float:
        if self.shape == "cylinder":
            return self.size[1]
        if self.shape == "box":
            return 2 * self.size[2]
        return 2 * self.size[0]


@dataclass(frozen=True)
class ObjectSpec:
    name: str  # what a person calls it: "medicine jar"
    kind: str  # what a detector can tell: jar, bottle, thermometer, apple, bread, bowl
    colours: tuple[str, ...]  # the colour names it shows, top first
    xy: tuple[float, float]  # m, base frame, on the table
    parts: tuple[Part, ...]
    mass: float  # kg
    yaw: float = 0.0  # rad about z

    @property
    def height(self) -> float:
        return max(p.offset + p.height / 2 for p in self.parts)

    @property
    def centre(self) -> FloatArray:
        """Centre of its bounding volume: what a detector's 3-D centroid is compared with."""
        return np.array([self.xy[0], self.xy[1], world.TABLE_TOP_Z + self.height / 2])


def _cylinder(radius: float, height: float, rgba: RGBA, bottom: float = 0.0) -> Part:
    return Part("cylinder", (radius, height), rgba, bottom + height / 2)


MEDICINE_JAR = ObjectSpec(
    "medicine jar",
    "jar",
    ("blue", "white"),
    (0.02, -0.30),
    (_cylinder(0.022, 0.058, _WHITE), _cylinder(0.023, 0.016, _BLUE, bottom=0.058)),
    mass=0.12,
)
RED_JAR = ObjectSpec(
    "red jar",
    "jar",
    ("red",),
    (-0.07, -0.53),
    (_cylinder(0.028, 0.055, _RED), _cylinder(0.030, 0.012, _DARK_RED, bottom=0.055)),
    mass=0.15,
)
SECOND_RED_JAR = ObjectSpec("red jar", "jar", ("red",), (-0.07, -0.35), RED_JAR.parts, mass=0.15)
BOTTLE = ObjectSpec(
    "bottle",
    "bottle",
    ("green",),
    (0.20, -0.57),
    (_cylinder(0.028, 0.11, _GREEN), _cylinder(0.013, 0.045, _GREEN, bottom=0.11)),
    mass=0.30,
)
THERMOMETER = ObjectSpec(
    "thermometer",
    "thermometer",
    ("grey",),
    (0.02, -0.585),
    (Part("box", (0.007, 0.065, 0.006), _GREY, 0.006),),
    mass=0.03,
)
APPLE = ObjectSpec(
    "apple", "apple", ("red",), (0.02, -0.43), (Part("sphere", (0.036,), _APPLE_RED, 0.036),), 0.18
)
BREAD = ObjectSpec(
    "bread",
    "bread",
    ("brown",),
    (0.13, -0.45),
    (Part("box", (0.045, 0.032, 0.016), _BREAD_BROWN, 0.016),),
    mass=0.04,
    yaw=0.0,  # long side along x: the hand's bar (across the fingers) then clears the cup and the bottle
)
SECOND_BOWL_XY = (world.SECOND_BOWL.centre[0], world.SECOND_BOWL.centre[1])


def second_bowl_spec() -> ObjectSpec:
    # The bowl itself is a static mesh (built in create_objects); this records what it is and shows.
    depth = (world.BOWL_FLOOR + world.BOWL_DEPTH) * SECOND_BOWL_SCALE
    radius = (world.BOWL_INNER_RADIUS + world.BOWL_WALL) * SECOND_BOWL_SCALE
    return ObjectSpec(
        "bowl of peas", "bowl", ("yellow", "green"), SECOND_BOWL_XY, (_cylinder(radius, depth, _YELLOW),), 0.0
    )


def layout(kind: ObjectLayout) -> tuple[ObjectSpec, ...]:
    if kind == "none":
        return ()
    objects = (MEDICINE_JAR, RED_JAR, BOTTLE, THERMOMETER, APPLE, BREAD, second_bowl_spec())
    return (*objects, SECOND_RED_JAR) if kind == "two_red_jars" else objects


@dataclass(frozen=True)
class ObjectTruth:
    """Where an object really is: for evaluation only, never for a decision."""

    name: str
    kind: str
    colours: tuple[str, ...]
    centre: FloatArray  # m, base frame: the centre of its bounding volume
    body: int


def _shape(client: int, part: Part) -> tuple[int, int]:
    if part.shape == "cylinder":
        radius, length = part.size
        collision = pb.createCollisionShape(
            pb.GEOM_CYLINDER, radius=radius, height=length, physicsClientId=client
        )
        visual = pb.createVisualShape(
            pb.GEOM_CYLINDER, radius=radius, length=length, rgbaColor=part.rgba, physicsClientId=client
        )
    elif part.shape == "box":
        collision = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=list(part.size), physicsClientId=client)
        visual = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=list(part.size), rgbaColor=part.rgba, physicsClientId=client
        )
    else:
        collision = pb.createCollisionShape(pb.GEOM_SPHERE, radius=part.size[0], physicsClientId=client)
        visual = pb.createVisualShape(
            pb.GEOM_SPHERE, radius=part.size[0], rgbaColor=part.rgba, physicsClientId=client
        )
    return collision, visual


def _create_solid(client: int, spec: ObjectSpec) -> int:
    """A rigid body of the spec's parts: the first is the base, the rest fixed links (a jar's cover)."""
    base, *rest = spec.parts
    base_collision, base_visual = _shape(client, base)
    shapes = [_shape(client, part) for part in rest]
    orientation = yaw_quat(spec.yaw).tolist()
    body = pb.createMultiBody(
        baseMass=spec.mass * (1.0 if not rest else 0.8),
        baseCollisionShapeIndex=base_collision,
        baseVisualShapeIndex=base_visual,
        basePosition=[spec.xy[0], spec.xy[1], world.TABLE_TOP_Z + base.offset],
        baseOrientation=orientation,
        linkMasses=[spec.mass * 0.2 / max(len(rest), 1)] * len(rest),
        linkCollisionShapeIndices=[c for c, _ in shapes],
        linkVisualShapeIndices=[v for _, v in shapes],
        linkPositions=[[0.0, 0.0, part.offset - base.offset] for part in rest],
        linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * len(rest),
        linkInertialFramePositions=[[0.0, 0.0, 0.0]] * len(rest),
        linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * len(rest),
        linkParentIndices=[0] * len(rest),
        linkJointTypes=[pb.JOINT_FIXED] * len(rest),
        linkJointAxis=[[0.0, 0.0, 1.0]] * len(rest),
        physicsClientId=client,
    )
    for link in range(-1, len(rest)):
        # Grippy enough for the Panda's fingers; spinning friction so a jar does not twirl when touched.
        pb.changeDynamics(
            body,
            link,
            lateralFriction=0.9,
            spinningFriction=0.002,
            rollingFriction=0.0005,
            restitution=0.0,
            physicsClientId=client,
        )
    return body


def _create_second_bowl(client: int, spec: ObjectSpec) -> tuple[int, Food]:
    """The second bowl and its peas: a settled pile of grains like the feeding bowl's (sim/food.py), so
    the spoon scoops them the same way; asleep until the spoon touches them (they cost nothing)."""
    bowl = world.BowlGeometry((spec.xy[0], spec.xy[1], world.TABLE_TOP_Z), SECOND_BOWL_SCALE)
    body = create_bowl(client, position=bowl.centre, scale=bowl.scale, rgba=_YELLOW)
    peas = FOOD_PROFILES[world.SECOND_BOWL_FOOD]
    return body, Food(client, peas, peas.count, seed=0, bowl=bowl)


class TableObjects:
    """The objects of one world. Engine thread only."""

    def __init__(self, client: int, kind: ObjectLayout) -> None:
        self._client = client
        self.specs = layout(kind)
        self.bodies: list[int] = []
        self.foods: list[Food] = []  # the food of each bowl on the table besides the feeding bowl
        for spec in self.specs:
            if spec.kind == "bowl":
                body, food = _create_second_bowl(client, spec)
                self.foods.append(food)
            else:
                body = _create_solid(client, spec)
            self.bodies.append(body)

    def truth(self) -> tuple[ObjectTruth, ...]:
        """Each object's bounding-volume centre where it is now (it may have been moved or knocked)."""
        out = []
        for spec, body in zip(self.specs, self.bodies, strict=True):
            position, orientation = pb.getBasePositionAndOrientation(body, physicsClientId=self._client)
            base = spec.parts[0]
            # The base link's origin is its solid's centre; the bounding centre is half the height up
            # the object's own axis from the table contact.
            axis = np.asarray(pb.getMatrixFromQuaternion(orientation), dtype=float).reshape(3, 3)[:, 2]
            bottom = np.asarray(position, dtype=float) - axis * (0.0 if spec.kind == "bowl" else base.offset)
            out.append(ObjectTruth(spec.name, spec.kind, spec.colours, bottom + axis * spec.height / 2, body))
        return tuple(out)
