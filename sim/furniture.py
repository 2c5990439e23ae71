"""The table and the bowls standing on it, and the physics settings of every client they are built in.

The shapes come from the layout (sim/world.py); the food that fills a bowl is sim/food.py's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pybullet as pb

from feedd.drivers.protocol import FloatArray
from sim import world


def configure_physics(client: int) -> None:
    """Gravity and the solver settings the grains are tuned for (DESIGN.md, "Measured on this kind of
    machine"): a 1 mm contact breaking threshold and 10 solver iterations."""
    pb.setGravity(0, 0, -world.GRAVITY, physicsClientId=client)
    pb.setPhysicsEngineParameter(
        fixedTimeStep=1.0 / world.PHYSICS_HZ,
        numSolverIterations=10,
        contactBreakingThreshold=0.001,
        physicsClientId=client,
    )


def create_table(client: int) -> int:
    (x0, x1), (y0, y1) = world.TABLE_X_RANGE, world.TABLE_Y_RANGE
    half = [(x1 - x0) / 2, (y1 - y0) / 2, world.TABLE_THICKNESS / 2]
    centre = [(x0 + x1) / 2, (y0 + y1) / 2, world.TABLE_TOP_Z - world.TABLE_THICKNESS / 2]
    collision = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=client)
    visual = pb.createVisualShape(
        pb.GEOM_BOX, halfExtents=half, rgbaColor=world.TABLE_RGBA, physicsClientId=client
    )
    return pb.createMultiBody(
        0, collision, visual, basePosition=centre, useMaximalCoordinates=True, physicsClientId=client
    )


def bowl_cap_radius(bowl: world.BowlGeometry = world.FEEDING_BOWL) -> float:
    """Radius of the sphere whose cap is the bowl's inner surface."""
    return (bowl.inner_radius**2 + bowl.depth**2) / (2 * bowl.depth)


def bowl_inner_height(
    r: FloatArray | float, bowl: world.BowlGeometry = world.FEEDING_BOWL
) -> FloatArray | float:
    """Height of the bowl's inner surface above the table at radius ``r`` from its axis."""
    sphere = bowl_cap_radius(bowl)
    return bowl.floor + sphere - np.sqrt(sphere**2 - np.minimum(r, bowl.inner_radius) ** 2)


def bowl_mesh(segments: int = 32, rings: int = 10) -> tuple[list[list[float]], list[int]]:
    """Vertices and triangle indices of the bowl (origin at the bowl's axis on the table): an inner
    and an outer spherical cap joined by a flat rim. Two skins so a grain cannot pass through."""
    sphere = bowl_cap_radius()
    top = math.asin(world.BOWL_INNER_RADIUS / sphere)
    inner: list[list[float]] = []
    outer: list[list[float]] = []
    for i in range(rings + 1):
        polar = top * i / rings
        for j in range(segments):
            azimuth = 2 * math.pi * j / segments
            c, s = math.cos(azimuth), math.sin(azimuth)
            for radius, target in ((sphere, inner), (sphere + world.BOWL_WALL, outer)):
                r = radius * math.sin(polar)
                z = world.BOWL_FLOOR + sphere - radius * math.cos(polar)
                target.append([r * c, r * s, z])
    vertices = inner + outer
    offset = len(inner)
    indices: list[int] = []

    def quad(a: int, b: int, c: int, d: int) -> None:
        indices.extend([a, b, c, a, c, d])

    for i in range(rings):
        for j in range(segments):
            a, b = i * segments + j, i * segments + (j + 1) % segments
            c, d = b + segments, a + segments
            quad(a, b, c, d)
            quad(offset + a, offset + d, offset + c, offset + b)
    rim = rings * segments
    for j in range(segments):
        a, b = rim + j, rim + (j + 1) % segments
        quad(a, offset + a, offset + b, b)
    return vertices, indices


def create_bowl(
    client: int,
    *,
    position: Sequence[float] | None = None,
    scale: float = 1.0,
    rgba: Sequence[float] = world.BOWL_RGBA,
) -> int:
    """The concave bowl as a static mesh: the feeding bowl by default, or a scaled one elsewhere."""
    vertices, indices = bowl_mesh()
    if scale != 1.0:
        vertices = (np.asarray(vertices) * scale).tolist()
    collision = pb.createCollisionShape(
        pb.GEOM_MESH,
        vertices=vertices,
        indices=indices,
        flags=pb.GEOM_FORCE_CONCAVE_TRIMESH,
        physicsClientId=client,
    )
    visual = pb.createVisualShape(
        pb.GEOM_MESH, vertices=vertices, indices=indices, rgbaColor=list(rgba), physicsClientId=client
    )
    # Maximal coordinates: a static rigid body does not join the grains' simulation island,
    # a static multibody would keep it awake.
    return pb.createMultiBody(
        0,
        collision,
        visual,
        basePosition=list(position) if position is not None else world.BOWL_CENTRE.tolist(),
        useMaximalCoordinates=True,
        physicsClientId=client,
    )


def textured_quad(
    client: int,
    corners: list[list[float]],
    normal: list[float],
    image: Path,
    position: tuple[float, ...] = (0.0, 0.0, 0.0),
) -> int:
    """A fixed, visual-only quad showing ``image``: ``corners`` are the image's top-left, top-right,
    bottom-right and bottom-left, in the body's frame at ``position``; ``normal`` is the side it faces."""
    visual = pb.createVisualShape(
        pb.GEOM_MESH,
        vertices=corners,
        indices=[0, 2, 1, 0, 3, 2],
        uvs=[[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]],
        normals=[normal] * 4,
        rgbaColor=[1, 1, 1, 1],
        physicsClientId=client,
    )
    body: int = pb.createMultiBody(
        0, -1, visual, basePosition=list(position), useMaximalCoordinates=True, physicsClientId=client
    )
    texture = pb.loadTexture(str(image), physicsClientId=client)
    pb.changeVisualShape(body, -1, textureUniqueId=texture, rgbaColor=[1, 1, 1, 1], physicsClientId=client)
    return body
