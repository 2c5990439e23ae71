"""The drinking cup on the table and the drink in it (the drinking paper's coloured plastic cup).

The cup is a light rigid body: a floor and a ring of wall slabs (a dynamic body cannot be a concave
mesh in Bullet), magenta, a hue nothing else on the table has, so the workspace camera's colour
classifier finds it (feedd/vision/cup.py). It stands on the table in the workspace camera's view, on
the robot's side of the objects (sim/objects.py) and clear of the bowl, the spoon's path and the spoon
holder.

The drink is ``DRINK_ML`` spheres, each 1 ml of water (1 g): a sphere of 0.6 ml (5.2 mm radius), the
rest of its millilitre the gaps of a random packing (about 60 % full), so N spheres fill a cup about as
high as N ml of water would. No friction, so it flows out over the rim when the cup tilts. It is a
granular stand-in for a liquid: no surface tension, no viscosity, no splashing; what it gets right is
volume, mass, where it goes, and that it pours out over the lowest point of the rim. It pours later
than water: from this cup with 200 ml, at about 65-70 degrees (water would at about 50).

What reached the mouth: a particle that has left the cup and is inside a small box at the lips (the
true mouth, in the head's frame) is taken in (removed, counted as drunk). Spilled: a particle that has
left the cup and was not drunk (on the table, on the arm, or fallen below the table, then removed).
Both are the simulator's truth, for evaluation only: the robot never reads them.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pybullet as pb

from feedd.drivers.protocol import FloatArray
from feedd.motion.rotations import yaw_quat
from sim import world
from sim.food import FoodProfile, _grain_visual
from sim.tools import CUP_HEIGHT, CUP_OUTER_RADIUS

CUP_XY = (0.24, -0.44)  # m, base frame: whole in the workspace camera's view, on its stand
CUP_WALL = 0.003
CUP_FLOOR = 0.004
CUP_MASS = 0.03  # kg: a plastic cup
# The cup stands on a stand this tall (a small shelf at the place setting): with the cup on the table top
# the Panda's elbow goes through the table in the one posture (wrist branch) that can also bring the cup
# to the face; the gradient planner cannot flip the wrist between them (measured with PyBullet's
# closest points along the planned path). 8 cm square, grey.
STAND_HEIGHT = 0.12
STAND_HALF = 0.04
STAND_RGBA = (0.55, 0.55, 0.58, 1.0)
CUP_RGBA = (0.85, 0.15, 0.65, 1.0)  # magenta plastic
_WALL_SEGMENTS = 15  # + the floor: pybullet takes at most 16 shapes in one array (17 segfaults)

DRINK_ML = 200
PARTICLE_SCALES = (0.8, 1.0, 1.2)  # of PARTICLE_RADIUS, a third each
# The mix's mean sphere is 0.6 ml: 5.2 mm for one size, scaled so the three average the same volume.
PARTICLE_RADIUS = (0.6 * 3.0e-6 / (4.0 * math.pi * float(np.mean(np.power(PARTICLE_SCALES, 3))))) ** (1 / 3)
PARTICLE_MASS = 0.001  # kg: 1 g
DRINK_RGBA = (0.55, 0.80, 0.95, 1.0)  # water, pale blue

# The lips' box in the head frame, relative to the mouth (x out of the face, y the person's left, z up):
# the open mouth is about 5 cm wide; what flows over a rim resting on the lower lip lands in it. The
# head has no collision shape (sim/person.py), so what misses the box falls: spilled.
MOUTH_BOX_LOWER = np.array([-0.05, -0.03, -0.04])
MOUTH_BOX_UPPER = np.array([0.02, 0.03, 0.015])
# The lips take the rim when it comes this close to the mouth and let it go past the second (hysteresis:
# no flicker while the cup tilts about the rim). The flow puts the rim 1.4 cm from the mouth.
LIPS_TAKE_RIM_M = 0.03
LIPS_LEAVE_RIM_M = 0.045
_LOST_BELOW_Z = -0.3  # fallen off the table's edge: spilled, and removed
_SLEEP_CHECK_PERIOD = 0.25  # s
_STILL_SPEED = 0.01  # m/s


def inner_radius() -> float:
    return CUP_OUTER_RADIUS - CUP_WALL


def rim_height() -> float:
    """Rim above the cup's bottom (m)."""
    return CUP_HEIGHT


def _shapes(client: int) -> tuple[int, int]:
    """The cup's compound collision and visual shapes (floor + wall slabs), origin at its bottom."""
    mid = CUP_OUTER_RADIUS - CUP_WALL / 2
    half_width = math.pi * CUP_OUTER_RADIUS / _WALL_SEGMENTS  # slabs overlap a little at the outer edge
    types: list[int] = [pb.GEOM_CYLINDER]
    halves: list[list[float]] = [[0.0, 0.0, 0.0]]
    positions: list[list[float]] = [[0.0, 0.0, CUP_FLOOR / 2]]
    orientations: list[list[float]] = [[0.0, 0.0, 0.0, 1.0]]
    for i in range(_WALL_SEGMENTS):
        angle = 2 * math.pi * i / _WALL_SEGMENTS
        types.append(pb.GEOM_BOX)
        halves.append([CUP_WALL / 2, half_width, CUP_HEIGHT / 2])
        positions.append([mid * math.cos(angle), mid * math.sin(angle), CUP_HEIGHT / 2])
        orientations.append(list(yaw_quat(angle)))
    radii = [CUP_OUTER_RADIUS] + [0.0] * _WALL_SEGMENTS
    lengths = [CUP_FLOOR] + [0.0] * _WALL_SEGMENTS
    collision = pb.createCollisionShapeArray(
        shapeTypes=types,
        radii=radii,
        halfExtents=halves,
        lengths=lengths,
        collisionFramePositions=positions,
        collisionFrameOrientations=orientations,
        physicsClientId=client,
    )
    visual = pb.createVisualShapeArray(
        shapeTypes=types,
        radii=radii,
        halfExtents=halves,
        lengths=lengths,
        rgbaColors=[list(CUP_RGBA)] * len(types),
        # both given, or pybullet's visual array reads past its inputs (a segfault)
        fileNames=[""] * len(types),
        meshScales=[[1.0, 1.0, 1.0]] * len(types),
        visualFramePositions=positions,
        visualFrameOrientations=orientations,
        physicsClientId=client,
    )
    return collision, visual


def _create_stand(client: int, xy: tuple[float, float]) -> int:
    half = [STAND_HALF, STAND_HALF, STAND_HEIGHT / 2]
    collision = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=client)
    visual = pb.createVisualShape(
        pb.GEOM_BOX, halfExtents=half, rgbaColor=list(STAND_RGBA), physicsClientId=client
    )
    body = pb.createMultiBody(
        0,
        collision,
        visual,
        basePosition=[xy[0], xy[1], world.TABLE_TOP_Z + STAND_HEIGHT / 2],
        physicsClientId=client,
    )
    pb.changeDynamics(body, -1, lateralFriction=0.9, physicsClientId=client)
    return body


def _create_cup(client: int, xy: tuple[float, float], z: float = world.TABLE_TOP_Z) -> int:
    collision, visual = _shapes(client)
    body = pb.createMultiBody(
        baseMass=CUP_MASS,
        baseCollisionShapeIndex=collision,
        baseVisualShapeIndex=visual,
        basePosition=[xy[0], xy[1], z],
        baseInertialFramePosition=[0.0, 0.0, 0.0],  # the base frame is the bottom (pose() reads it)
        physicsClientId=client,
    )
    pb.changeDynamics(
        body, -1, lateralFriction=0.9, spinningFriction=0.002, restitution=0.0, physicsClientId=client
    )
    return body


def _particle_visual(client: int, radius: float) -> int:
    """An icosahedron, as the food's grains (sim/food.py): the scene camera sees the drink at the lips,
    and TinyRenderer's cost grows with triangles (200 GEOM_SPHERE visuals stalled a frame for a second)."""
    look = FoodProfile("drink", radius, PARTICLE_MASS, 0.0, 0.0, 0.0, DRINK_RGBA, 0)
    return _grain_visual(client, look)


def _create_particles(client: int, positions: FloatArray) -> list[int]:
    """Particle i gets size ``i % 3`` of PARTICLE_SCALES (a mix: one size would stack in layers that
    interlock and hold like a solid until the cup is nearly on its side)."""
    groups: list[list[int]] = []
    for scale in PARTICLE_SCALES:
        radius = PARTICLE_RADIUS * scale
        collision = pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius, physicsClientId=client)
        visual = _particle_visual(client, radius)
        mine = np.asarray(positions)[len(groups) :: len(PARTICLE_SCALES)]
        if len(mine) == 0:
            groups.append([])
            continue
        created = pb.createMultiBody(
            PARTICLE_MASS,
            collision,
            visual,
            basePosition=[0, 0, 0],
            batchPositions=mine.tolist(),
            useMaximalCoordinates=True,
            physicsClientId=client,
        )
        groups.append([created] if isinstance(created, int) else list(created))
    particles = [groups[i % len(groups)][i // len(groups)] for i in range(len(positions))]
    for particle in particles:
        pb.changeDynamics(
            particle,
            -1,
            lateralFriction=0.0,
            spinningFriction=0.0,
            rollingFriction=0.0,
            restitution=0.0,
            linearDamping=0.05,
            activationState=pb.ACTIVATION_STATE_ENABLE_SLEEPING,
            physicsClientId=client,
        )
    return particles


def _pour_positions(count: int) -> FloatArray:
    """Particle centres in loose staggered layers inside the cup (cup frame), for the settle run."""
    largest = PARTICLE_RADIUS * max(PARTICLE_SCALES)
    spacing = 2.05 * largest
    reach = inner_radius() - largest - 0.001
    points: list[list[float]] = []
    layer = 0
    while len(points) < count:
        offset = 0.5 * spacing * (layer % 2)
        grid = np.arange(-reach, reach + 1e-9, spacing) + offset
        for x in grid:
            for y in grid:
                if math.hypot(x, y) <= reach and len(points) < count:
                    points.append([x, y, CUP_FLOOR + largest + 0.001 + layer * spacing])
        layer += 1
    return np.array(points)


_settled: dict[int, FloatArray] = {}
_settled_lock = threading.Lock()


def settled_drink_cache() -> dict[int, FloatArray]:
    """The drinks settled so far (see sim.food.settled_cache)."""
    with _settled_lock:
        return dict(_settled)


def warm_settled_drink_cache(drinks: dict[int, FloatArray]) -> None:
    with _settled_lock:
        _settled.update(drinks)


def settled_drink(count: int, settle_time: float = 2.0) -> FloatArray:
    """Particle centres (cup frame) of ``count`` ml poured and settled in a standing cup (cached)."""
    with _settled_lock:
        if count not in _settled:
            client = pb.connect(pb.DIRECT)
            try:
                pb.setGravity(0, 0, -world.GRAVITY, physicsClientId=client)
                pb.setPhysicsEngineParameter(
                    fixedTimeStep=1.0 / world.PHYSICS_HZ, numSolverIterations=10, physicsClientId=client
                )
                plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=client)
                pb.createMultiBody(0, plane, physicsClientId=client)
                cup = _create_cup(client, (0.0, 0.0))
                pb.changeDynamics(cup, -1, mass=0.0, physicsClientId=client)  # held still while it settles
                particles = _create_particles(client, _pour_positions(count))
                for _ in range(int(settle_time * world.PHYSICS_HZ)):
                    pb.stepSimulation(physicsClientId=client)
                _settled[count] = np.array(
                    [pb.getBasePositionAndOrientation(p, physicsClientId=client)[0] for p in particles]
                ).reshape(-1, 3)
            finally:
                pb.disconnect(client)
        return _settled[count].copy()


@dataclass(frozen=True)
class CupTruth:
    """The cup and its drink as they really are: for evaluation only, never for a decision."""

    position: FloatArray  # the centre of the cup's bottom, base frame (m)
    tilt_deg: float  # the cup's axis from vertical
    speed: float  # m/s of its bottom
    on_table: bool  # standing on its stand on the table, upright and still
    ml_in_cup: float
    ml_drunk: float  # in total so far
    ml_spilled: float  # in total so far (out of the cup and not drunk)
    body: int


class Cup:
    """The cup and its drink in one world. Engine thread only."""

    def __init__(self, client: int, xy: tuple[float, float] = CUP_XY, ml: int = DRINK_ML) -> None:
        self._client = client
        self.stand = _create_stand(client, xy)
        self.rest_z = world.TABLE_TOP_Z + STAND_HEIGHT  # where the cup's bottom stands
        self.body = _create_cup(client, xy, self.rest_z)
        base = np.array([xy[0], xy[1], self.rest_z])
        self.particles: list[int] = _create_particles(client, settled_drink(ml) + base) if ml > 0 else []
        self.drunk = 0
        self.lost = 0  # fallen off the table: spilled and removed
        self._next_sleep_check = 0.0
        # Put to sleep, the drink is where it was until the cup moves: (the cup's pose then, the drink's
        # positions). Reading 200 particles costs 0.4 ms, and it was read every watch and every advance.
        self._rest: tuple[FloatArray, FloatArray] | None = None
        pb.changeDynamics(
            self.body, -1, activationState=pb.ACTIVATION_STATE_ENABLE_SLEEPING, physicsClientId=client
        )
        self._sleep(self.particles)

    def pose(self) -> FloatArray:
        position, orientation = pb.getBasePositionAndOrientation(self.body, physicsClientId=self._client)
        pose = np.eye(4)
        pose[:3, :3] = np.asarray(pb.getMatrixFromQuaternion(orientation), dtype=float).reshape(3, 3)
        pose[:3, 3] = position
        return pose

    def rim_distance(self, point: FloatArray) -> float:
        """From ``point`` to the nearest point of the rim's outer edge (m)."""
        pose = self.pose()
        local = (np.asarray(point, dtype=float) - pose[:3, 3]) @ pose[:3, :3]
        radial = float(np.hypot(local[0], local[1]))
        direction = local[:2] / radial if radial > 1e-9 else np.array([1.0, 0.0])
        nearest = np.array([*(CUP_OUTER_RADIUS * direction), CUP_HEIGHT])
        return float(np.linalg.norm(local - nearest))

    def lips_on_rim(self, mouth: FloatArray, were: bool) -> bool:
        """Whether the lips hold the rim now, given whether they did (``were``)."""
        return self.rim_distance(mouth) < (LIPS_LEAVE_RIM_M if were else LIPS_TAKE_RIM_M)

    def _at_rest(self) -> bool:
        """The drink sleeps in a cup that has not moved at all since (a touch would have moved it)."""
        if self._rest is None:
            return False
        if np.array_equal(self.pose(), self._rest[0]):
            return True
        self._rest = None
        return False

    def _positions(self) -> FloatArray:
        if self._at_rest():
            assert self._rest is not None
            return self._rest[1]
        return np.array(
            [pb.getBasePositionAndOrientation(p, physicsClientId=self._client)[0] for p in self.particles]
        ).reshape(-1, 3)

    def _inside(self, positions: FloatArray, pose: FloatArray) -> npt.NDArray[np.bool_]:
        """Which positions are inside the cup (with a particle's margin over the rim)."""
        local = (positions - pose[:3, 3]) @ pose[:3, :3]
        radial = np.hypot(local[:, 0], local[:, 1])
        inside: npt.NDArray[np.bool_] = (radial < inner_radius() + 0.002) & (local[:, 2] > -0.002)
        inside &= local[:, 2] < CUP_HEIGHT + PARTICLE_RADIUS * max(PARTICLE_SCALES)
        return inside

    def update(self, now: float, head_pose: FloatArray, mouth: FloatArray) -> None:
        """Take in what reached the lips; drop what fell off the table; let a still drink sleep."""
        if not self.particles or self._at_rest():
            return
        positions = self._positions()
        pose = self.pose()
        outside = ~self._inside(positions, pose)
        in_head = (positions - mouth) @ head_pose[:3, :3]
        at_lips = np.all((in_head >= MOUTH_BOX_LOWER) & (in_head <= MOUTH_BOX_UPPER), axis=1) & outside
        fallen = positions[:, 2] < _LOST_BELOW_Z
        remove = at_lips | fallen
        if np.any(remove):
            for particle, gone in zip(self.particles, remove, strict=True):
                if gone:
                    pb.removeBody(particle, physicsClientId=self._client)
            self.drunk += int(np.count_nonzero(at_lips))
            self.lost += int(np.count_nonzero(fallen & ~at_lips))
            self.particles = [p for p, gone in zip(self.particles, remove, strict=True) if not gone]
        if now >= self._next_sleep_check:
            self._next_sleep_check = now + _SLEEP_CHECK_PERIOD
            self._maybe_sleep()

    def _maybe_sleep(self) -> None:
        """A drink at rest in a cup at rest costs nothing: put it to sleep (a touch wakes it)."""
        velocity, _ = pb.getBaseVelocity(self.body, physicsClientId=self._client)
        if float(np.linalg.norm(velocity)) > _STILL_SPEED:
            return
        for particle in self.particles:
            v, _ = pb.getBaseVelocity(particle, physicsClientId=self._client)
            if float(np.linalg.norm(v)) > _STILL_SPEED:
                return
        self._sleep(self.particles)

    def _sleep(self, particles: list[int]) -> None:
        # The cup too: an awake cup keeps the drink it touches awake (one island), and ~200 awake
        # spheres cost about 3 ms a substep. Anything that touches the cup (the fingers) wakes it all.
        for body in (self.body, *particles):
            pb.changeDynamics(
                body, -1, activationState=pb.ACTIVATION_STATE_SLEEP, physicsClientId=self._client
            )
        self._rest = None  # read the drink where it lies now, then keep it
        self._rest = (self.pose(), self._positions())

    def truth(self) -> CupTruth:
        pose = self.pose()
        in_cup = int(np.count_nonzero(self._inside(self._positions(), pose))) if self.particles else 0
        tilt = math.degrees(math.acos(float(np.clip(pose[2, 2], -1.0, 1.0))))
        velocity, _ = pb.getBaseVelocity(self.body, physicsClientId=self._client)
        speed = float(np.linalg.norm(velocity))
        on_table = abs(float(pose[2, 3]) - self.rest_z) < 0.005 and tilt < 5.0 and speed < 0.02
        return CupTruth(
            position=pose[:3, 3].copy(),
            tilt_deg=tilt,
            speed=speed,
            on_table=on_table,
            ml_in_cup=float(in_cup),
            ml_drunk=float(self.drunk),
            ml_spilled=float(len(self.particles) - in_cup + self.lost),
            body=self.body,
        )
