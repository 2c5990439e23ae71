"""Named operations on the world, for tests, benches and tools: ``await engine.run(op, *args)``.

Each runs in the physics process (sim/physics_process.py) as ``op(world, *args, **kwargs)`` and
returns a value that pickles. They read the world's truth for evaluation and set-up; no meal
decision may use them (the daemon sees the world only through the driver protocol).
"""

from __future__ import annotations

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from feedd.drivers.protocol import FloatArray, Frame
from sim.cameras import CameraSpec, render
from sim.food import food_surface_height
from sim.scene import SimWorld, StepCost
from sim.tools import body_pose


def tool_pose(world: SimWorld) -> FloatArray:
    """Where the arm's tool frame (the spoon frame of its grasp) really is."""
    return world.tool_pose()


def spoon_pose(world: SimWorld) -> FloatArray:
    """Where the spoon body is: in the fingers, in its holder or dropped."""
    return body_pose(world.client, world.arm.spoon)


def spoon_in_hand(world: SimWorld) -> FloatArray:
    """The spoon's pose in the tool frame: the identity when it sits in its keyed grasp."""
    return np.linalg.inv(world.arm.tool_pose()) @ body_pose(world.client, world.arm.spoon)


def last_grasp_error(world: SimWorld) -> FloatArray:
    return np.array(world.arm.grasp.last_grasp_error, dtype=float)


def object_pose(world: SimWorld, name: str) -> FloatArray:
    """The pose of the first table object called ``name``; KeyError when there is none."""
    for truth in world.objects.truth():
        if truth.name == name:
            return body_pose(world.client, truth.body)
    raise KeyError(f"no object {name!r} on the table")


def fingertips(world: SimWorld) -> tuple[FloatArray, float, FloatArray]:
    """The fingers' boxes' mean centre, their lowest point and Franka's grasp-target link origin."""
    arm = world.arm
    boxes = [np.array(pb.getAABB(arm.body, f, physicsClientId=world.client)) for f in arm.layout.finger_links]
    target = next(
        joint
        for joint in range(pb.getNumJoints(arm.body, physicsClientId=world.client))
        if pb.getJointInfo(arm.body, joint, physicsClientId=world.client)[12].decode() == "panda_grasptarget"
    )
    origin = pb.getLinkState(arm.body, target, physicsClientId=world.client)[4]
    centres = np.array([(box[0] + box[1]) / 2 for box in boxes])
    return centres.mean(axis=0), float(min(box[0][2] for box in boxes)), np.array(origin)


def grams_in_bowl(world: SimWorld) -> float:
    return float(world.food.grams_in_bowl())


def grain_count(world: SimWorld) -> int:
    return len(world.food.grains)


def grain_freeze(world: SimWorld) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """The feeding bowl's grains: (positions, masses in kg, frozen or not), for the freeze's tests."""
    food = world.food
    masses = [pb.getDynamicsInfo(g, -1, physicsClientId=world.client)[0] for g in food.grains]
    frozen_now = food.frozen
    frozen = [g in frozen_now for g in food.grains]
    return food.positions(), np.array(masses), np.array(frozen, dtype=bool)


def grain_grams(world: SimWorld) -> float:
    return float(world.food.grain_grams)


def surface_height(world: SimWorld, xy: FloatArray) -> float:
    """Height of the feeding bowl's food surface above ``xy``."""
    return food_surface_height(
        world.food.positions(), np.asarray(xy, dtype=float), world.food.profile.grain_radius
    )


def render_spoon_camera(world: SimWorld, spec: CameraSpec) -> tuple[Frame, float]:
    """A spoon-camera frame rendered now with ``spec`` (any resolution, with depth if it asks), and the
    true grams on the spoon."""
    frame = render(world.client, spec, world.arm.spoon_camera_pose(), world.physics_time, 0)
    return frame, float(world.food.grams_on_spoon(world.arm.tool_pose()))


def start_cost(world: SimWorld) -> None:
    """Record the wall time of every physics step and render from now on (bench/bench_sim.py)."""
    world.cost = StepCost()


def take_cost(world: SimWorld) -> StepCost:
    """The costs recorded since ``start_cost``; recording goes on, from empty."""
    cost = world.cost if world.cost is not None else StepCost()
    world.cost = StepCost()
    return cost


def add_ball(
    world: SimWorld, position: FloatArray, radius: float, rgba: tuple[float, ...] = (1.0, 0.0, 0.0, 1.0)
) -> int:
    """A visual-only ball fixed at ``position`` (a camera target); its body id."""
    shape = pb.createVisualShape(
        pb.GEOM_SPHERE, radius=radius, rgbaColor=list(rgba), physicsClientId=world.client
    )
    body: int = pb.createMultiBody(
        0, -1, shape, np.asarray(position, dtype=float).tolist(), physicsClientId=world.client
    )
    return body


def set_mouth_open(world: SimWorld, mouth_open: bool) -> None:
    """Open or close the person's mouth (the face's texture) from the next render on. It holds until
    the scripted pattern ([driver.settings.mouth]) next changes its answer ("closed" never does)."""
    world.person.set_mouth_open(mouth_open)


def mouth_open(world: SimWorld) -> bool:
    return world.person.mouth_open
