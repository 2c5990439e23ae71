"""The food in a bowl: small rigid sphere grains, and the ground truth of where they are.

The bowl itself and the physics settings are sim/furniture.py's. Grain tuning follows DESIGN.md
("Measured on this kind of machine"): a 1 mm contact breaking threshold, maximal coordinates,
10 solver iterations and no rolling friction. Grains touching each
other form one simulation island that Bullet never puts to sleep on its own (some grain always
jitters), so the food forces the bowl's grains to sleep once they have been still for a while and
the spoon is away; the spoon wakes them by touching them. With the setting ``freeze_far_grains``
(off by default) it freezes them instead (static bodies that only moving bodies meet), and while the
spoon is in the bowl freezes those far from it; the spoon thaws them as it nears them
(FREEZE_DISTANCE below).

Every world starts from the same settled pile: the grains are dropped and settled once per
(food, count, seed) in a scratch client, and each world creates them at the settled positions.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from feedd.drivers.protocol import FloatArray
from sim import world
from sim.furniture import bowl_inner_height, configure_physics, create_bowl, create_table
from sim.spoon import BOWL_REGION_LOWER, BOWL_REGION_UPPER


@dataclass(frozen=True)
class FoodProfile:
    name: str
    grain_radius: float  # m
    grain_mass: float  # kg; one sim grain stands for a small clump, so a good scoop weighs grams
    lateral_friction: float
    spinning_friction: float
    angular_damping: float  # stands in for rolling friction, which costs solver time
    rgba: tuple[float, float, float, float]
    count: int


FOOD_PROFILES: dict[str, FoodProfile] = {
    # Fried rice: sticky and off-white/light yellow. A full spoon holds 35-40 grains, ~4.5-5 g (the paper's
    # 4.8 g per bite with feedback, 3.2 g without).
    "rice": FoodProfile(
        name="rice",
        grain_radius=0.00225,
        grain_mass=0.00013,
        lateral_friction=0.9,
        spinning_friction=0.001,
        angular_damping=0.9,
        rgba=(0.96, 0.88, 0.62, 1.0),
        # 300 grains made a pile 3.2 cm in radius that the scoops dug out by the fourth bite (rice does
        # not fill the holes, as the feeding paper saw); 550 (about 72 g) serves a 10-bite demo.
        count=550,
    ),
    # Peanuts: tan-brown, bigger and heavier, they roll and settle back into a scooped hole.
    "peanuts": FoodProfile(
        name="peanuts",
        grain_radius=0.0035,
        grain_mass=0.00045,
        lateral_friction=0.6,
        spinning_friction=0.001,
        angular_damping=0.6,
        rgba=(0.74, 0.52, 0.30, 1.0),
        count=180,
    ),
    # Green peas, for the second bowl (sim/objects.py): 8 mm across and 0.28 g each (a real pea's size
    # at water's density), one sim pea for one pea. Buttered peas: they roll, but damped and grippy
    # enough that a few stay on a level spoon (with rice's 0.9 damping and friction the spoon keeps
    # 3-7 of them; at 0.5 most roll off as it levels). 140 fill the small bowl about to its rim.
    "peas": FoodProfile(
        name="peas",
        grain_radius=0.004,
        grain_mass=0.00028,
        lateral_friction=0.9,
        spinning_friction=0.001,
        angular_damping=0.9,
        rgba=(0.35, 0.70, 0.15, 1.0),
        count=140,
    ),
}

_SLEEP_CHECK_PERIOD = 0.25  # s of sim time
_STILL_SPEED = 0.01  # m/s
_STILL_CHECKS = 2  # consecutive still checks before the bowl's grains are frozen (or put to sleep)
# Grains that cannot move stand still as static bodies ("frozen": mass 0, asleep, and in a collision
# group that meets only moving bodies, so Bullet pairs them neither with each other nor with the table
# and the bowl): a still pile at rest (550 rice grains cost 0.9 ms a physics step asleep, 0.02 frozen),
# and while the spoon is in the bowl every grain farther than FREEZE_DISTANCE from it (its bowl and the
# handle's first 1.2 cm: SPOON_REACH, tool frame; one island of 550 awake grains cost 9 ms a step). A
# frozen grain thaws when the spoon comes within THAW_DISTANCE (hysteresis: no flicker) or anything
# that moves touches it (the arm, the spoon, the cup), and all thaw when the spoon leaves the bowl, to
# settle into the hole it left. Checks are 50 ms apart; a grain also thaws within the distance the
# spoon moved since the last check (2.5 mm at the default 1/5-speed scoop, 8 mm at full speed).
# bench/bench_freeze.py measures what it saves and what a scoop carries: about 0.26 g more than with
# every grain simulated (the unfrozen pile creeps), so the setting is off by default.
FREEZE_DISTANCE = 0.015  # m
THAW_DISTANCE = 0.008  # m
SPOON_REACH_LOWER = np.array([-0.035, -0.02, -0.005])
SPOON_REACH_UPPER = np.array([0.03, 0.02, 0.035])
# Bullet's default filter: a moving body is in group 1 and meets every group; a static one (the table,
# the bowl) is in group 2 and meets all but group 2. A frozen grain in group 4 meeting group 1 only.
_FROZEN_GROUP, _FROZEN_MASK = 4, 1
_MOVING_GROUP, _MOVING_MASK = 1, -1
_FREEZE_CHECK_PERIOD = 0.05  # s of sim time


def _grain_visual(client: int, profile: FoodProfile) -> int:
    # An icosahedron: a 4 mm grain is a few pixels wide, and TinyRenderer's cost grows with
    # triangles (a GEOM_SPHERE visual has hundreds).
    t = (1 + math.sqrt(5)) / 2
    raw = np.array(
        [
            [-1, t, 0],
            [1, t, 0],
            [-1, -t, 0],
            [1, -t, 0],
            [0, -1, t],
            [0, 1, t],
            [0, -1, -t],
            [0, 1, -t],
            [t, 0, -1],
            [t, 0, 1],
            [-t, 0, -1],
            [-t, 0, 1],
        ],
        dtype=float,
    )
    vertices = raw / np.linalg.norm(raw, axis=1, keepdims=True) * profile.grain_radius
    faces = [
        0,
        11,
        5,
        0,
        5,
        1,
        0,
        1,
        7,
        0,
        7,
        10,
        0,
        10,
        11,
        1,
        5,
        9,
        5,
        11,
        4,
        11,
        10,
        2,
        10,
        7,
        6,
        7,
        1,
        8,
        3,
        9,
        4,
        3,
        4,
        2,
        3,
        2,
        6,
        3,
        6,
        8,
        3,
        8,
        9,
        4,
        9,
        5,
        2,
        4,
        11,
        6,
        2,
        10,
        8,
        6,
        7,
        9,
        8,
        1,
    ]
    normals = (vertices / profile.grain_radius).tolist()
    return pb.createVisualShape(
        pb.GEOM_MESH,
        vertices=vertices.tolist(),
        indices=faces,
        normals=normals,
        rgbaColor=profile.rgba,
        physicsClientId=client,
    )


def _create_grains(client: int, profile: FoodProfile, positions: FloatArray) -> list[int]:
    if len(positions) == 0:
        return []
    collision = pb.createCollisionShape(pb.GEOM_SPHERE, radius=profile.grain_radius, physicsClientId=client)
    visual = _grain_visual(client, profile)
    created = pb.createMultiBody(
        profile.grain_mass,
        collision,
        visual,
        basePosition=[0, 0, 0],
        batchPositions=np.asarray(positions).tolist(),
        useMaximalCoordinates=True,
        physicsClientId=client,
    )
    grains = [created] if isinstance(created, int) else list(created)
    for grain in grains:
        pb.changeDynamics(
            grain,
            -1,
            lateralFriction=profile.lateral_friction,
            spinningFriction=profile.spinning_friction,
            rollingFriction=0.0,
            restitution=0.0,
            angularDamping=profile.angular_damping,
            activationState=pb.ACTIVATION_STATE_ENABLE_SLEEPING,
            physicsClientId=client,
        )
    return grains


def drop_positions(
    profile: FoodProfile, count: int, rng: np.random.Generator, bowl: world.BowlGeometry = world.FEEDING_BOWL
) -> FloatArray:
    """Grain centres in loose layers following the bowl's inner surface, for the settle run."""
    spacing = 2.1 * profile.grain_radius
    reach = bowl.inner_radius - 2 * profile.grain_radius
    points: list[list[float]] = []
    layer = 0
    while len(points) < 4 * count:  # candidates for a mound, not just the bottom layers
        offset = 0.5 * spacing * (layer % 2)
        grid = np.arange(-reach, reach, spacing) + offset
        for x in grid:
            for y in grid:
                r = math.hypot(x, y)
                if r > reach:
                    continue
                z = float(bowl_inner_height(r, bowl)) + 1.2 * profile.grain_radius + layer * spacing
                jitter = rng.uniform(-0.1, 0.1, size=2) * profile.grain_radius
                points.append([x + jitter[0], y + jitter[1], z])
        layer += 1
    # A mound in the middle (about 25 degrees, what sticky rice holds), not a flat layer.
    chosen = np.array(points)
    order = np.argsort(np.hypot(chosen[:, 0], chosen[:, 1]) + 2 * chosen[:, 2])
    return chosen[order[:count]] + np.asarray(bowl.centre)


SettledKey = tuple[str, int, int, world.BowlGeometry]
_settled: dict[SettledKey, FloatArray] = {}
_settled_lock = threading.Lock()


def settled_cache() -> dict[SettledKey, FloatArray]:
    """The piles settled so far. The physics process hands them to the daemon, which gives them to
    the next world's process: settling a pile takes seconds, a new process would redo it each time."""
    with _settled_lock:
        return dict(_settled)


def warm_settled_cache(piles: dict[SettledKey, FloatArray]) -> None:
    with _settled_lock:
        _settled.update(piles)


def settled_positions(
    profile: FoodProfile,
    count: int,
    seed: int,
    settle_time: float = 1.5,
    bowl: world.BowlGeometry = world.FEEDING_BOWL,
) -> FloatArray:
    """Grain centres of a pile dropped into ``bowl`` and settled (cached per food, count, seed, bowl)."""
    key = (profile.name, count, seed, bowl)
    with _settled_lock:
        if key not in _settled:
            client = pb.connect(pb.DIRECT)
            try:
                configure_physics(client)
                create_table(client)
                create_bowl(client, position=bowl.centre, scale=bowl.scale)
                grains = _create_grains(
                    client, profile, drop_positions(profile, count, np.random.default_rng(seed), bowl)
                )
                for _ in range(int(settle_time * world.PHYSICS_HZ)):
                    pb.stepSimulation(physicsClientId=client)
                _settled[key] = np.array(
                    [pb.getBasePositionAndOrientation(g, physicsClientId=client)[0] for g in grains]
                ).reshape(-1, 3)
            finally:
                pb.disconnect(client)
        return _settled[key].copy()


def distance_to_box(points: FloatArray, pose: FloatArray, lower: FloatArray, upper: FloatArray) -> FloatArray:
    """Distance of each of ``points`` from the box [lower, upper] given in the frame ``pose`` (0 inside)."""
    local = (points - pose[:3, 3]) @ pose[:3, :3]
    return np.asarray(np.linalg.norm(local - np.clip(local, lower, upper), axis=1))


def food_surface_height(
    grain_positions: FloatArray, xy: FloatArray, grain_radius: float, reach: float = 0.012
) -> float:
    """Height of the food's top surface near ``xy``: the highest grain top within ``reach``."""
    offset = np.hypot(grain_positions[:, 0] - xy[0], grain_positions[:, 1] - xy[1])
    near = grain_positions[offset < reach]
    if len(near) == 0:
        raise ValueError(f"no food within {reach} m of {xy}")
    return float(near[:, 2].max() + grain_radius)


class Food:
    """The grains of one bowl of one world. Engine thread only."""

    def __init__(
        self,
        client: int,
        profile: FoodProfile,
        count: int,
        seed: int,
        bowl: world.BowlGeometry = world.FEEDING_BOWL,
    ) -> None:
        self._client = client
        self.profile = profile
        self.bowl = bowl
        positions = settled_positions(profile, count, seed, bowl=bowl)
        self.grains: list[int] = _create_grains(client, profile, positions)
        self.grams_eaten = 0.0
        self.grains_eaten = 0
        self._next_sleep_check = 0.0
        self._still_checks = 0
        self._next_freeze_check = 0.0
        self._frozen: set[int] = set()
        self._last_spoon: FloatArray | None = None  # where the spoon was at the last check, if near
        self.freeze = False  # SimSettings.freeze_far_grains
        self._force_sleep()

    @property
    def grain_grams(self) -> float:
        return self.profile.grain_mass * 1000.0

    def positions(self, grains: list[int] | None = None) -> FloatArray:
        """Centres of ``grains`` (default: all of this bowl's)."""
        return np.array(
            [
                pb.getBasePositionAndOrientation(g, physicsClientId=self._client)[0]
                for g in (self.grains if grains is None else grains)
            ]
        ).reshape(-1, 3)

    def _speeds(self, grains: list[int]) -> FloatArray:
        """Linear speeds of ``grains``, m/s."""
        return np.array(
            [np.linalg.norm(pb.getBaseVelocity(g, physicsClientId=self._client)[0]) for g in grains]
        )

    def on_spoon(self, tool_pose: FloatArray) -> list[int]:
        """Grains whose centres lie in the spoon bowl's region of the tool frame."""
        if not self.grains:
            return []
        positions = self.positions()
        local = (positions - tool_pose[:3, 3]) @ tool_pose[:3, :3]
        inside = np.all((local >= BOWL_REGION_LOWER) & (local <= BOWL_REGION_UPPER), axis=1)
        return [g for g, keep in zip(self.grains, inside, strict=True) if keep]

    def grams_on_spoon(self, tool_pose: FloatArray) -> float:
        return len(self.on_spoon(tool_pose)) * self.grain_grams

    def in_bowl(self, positions: FloatArray) -> NDArray[np.bool_]:
        """Which of the grains at ``positions`` lie inside the bowl."""
        offset = positions - np.asarray(self.bowl.centre)
        return (np.hypot(offset[:, 0], offset[:, 1]) < self.bowl.inner_radius) & (
            offset[:, 2] < self.bowl.rim_height + 0.01
        )

    def grams_in_bowl(self) -> float:
        return (
            int(np.count_nonzero(self.in_bowl(self.positions()))) * self.grain_grams if self.grains else 0.0
        )

    def eat(self, grains: list[int]) -> float:
        """Remove ``grains`` from the world as eaten; returns their grams."""
        for grain in grains:
            pb.removeBody(grain, physicsClientId=self._client)
        eaten = set(grains)
        self._frozen -= eaten
        self.grains = [g for g in self.grains if g not in eaten]
        grams = len(grains) * self.grain_grams
        self.grams_eaten += grams
        self.grains_eaten += len(grains)
        return grams

    @property
    def frozen(self) -> frozenset[int]:
        """The grains standing still as static bodies now (maintain_freeze)."""
        return frozenset(self._frozen)

    def spoon_near(self, tool_position: FloatArray) -> bool:
        """Whether the spoon is over the bowl, low enough to reach into it soon."""
        offset = tool_position - np.asarray(self.bowl.centre)
        return math.hypot(offset[0], offset[1]) < self.bowl.inner_radius + 0.05 and offset[2] < 0.12

    def maintain_freeze(self, now: float, tool_pose: FloatArray, tools: tuple[int, ...]) -> None:
        """Thaw the frozen grains that ``tools`` touch; while the spoon is in the bowl, freeze the still
        grains far from it and thaw those it nears; when it leaves, thaw them all (awake, to settle
        into the hole; maintain_sleep freezes them again once they are still)."""
        if not self.freeze or now + 1e-9 < self._next_freeze_check or not self.grains:
            return
        self._next_freeze_check = now + _FREEZE_CHECK_PERIOD
        touched = self._touched(tools)
        thaw = touched & self._frozen
        position = tool_pose[:3, 3]
        near, was_near = self.spoon_near(position), self._last_spoon is not None
        # How far the spoon may come before the next check: a grain that close thaws now.
        travel = 0.0 if self._last_spoon is None else float(np.linalg.norm(position - self._last_spoon))
        self._last_spoon = position.copy() if near else None
        if not near:
            self.thaw(sorted(self._frozen if was_near else thaw))
            return
        positions = self.positions()
        distance = distance_to_box(positions, tool_pose, SPOON_REACH_LOWER, SPOON_REACH_UPPER)
        in_bowl = self.in_bowl(positions)
        thaw_within = THAW_DISTANCE + travel
        freeze_beyond = max(FREEZE_DISTANCE, thaw_within)
        for grain, d, inside in zip(self.grains, distance, in_bowl, strict=True):
            if grain in self._frozen:
                if d < thaw_within:
                    thaw.add(grain)
            elif inside and d > freeze_beyond and grain not in touched and self._still(grain):
                self._freeze(grain)
        self.thaw(sorted(thaw))

    def _touched(self, tools: tuple[int, ...]) -> set[int]:
        """The bodies that ``tools`` touch now."""
        touched: set[int] = set()
        for tool in tools:
            contacts = pb.getContactPoints(bodyA=tool, physicsClientId=self._client)
            touched.update(point[2] for point in contacts)
        return touched

    def _still(self, grain: int) -> bool:
        return bool(self._speeds([grain])[0] < _STILL_SPEED)

    def _freeze(self, grain: int) -> None:
        client = self._client
        pb.resetBaseVelocity(grain, [0, 0, 0], [0, 0, 0], physicsClientId=client)
        pb.changeDynamics(grain, -1, mass=0.0, physicsClientId=client)
        pb.changeDynamics(grain, -1, activationState=pb.ACTIVATION_STATE_SLEEP, physicsClientId=client)
        pb.setCollisionFilterGroupMask(grain, -1, _FROZEN_GROUP, _FROZEN_MASK, physicsClientId=client)
        self._frozen.add(grain)

    def thaw(self, grains: list[int]) -> None:
        """Give frozen ``grains`` back their mass, awake (any others are left as they are)."""
        client = self._client
        for grain in grains:
            if grain not in self._frozen:
                continue
            pb.setCollisionFilterGroupMask(grain, -1, _MOVING_GROUP, _MOVING_MASK, physicsClientId=client)
            pb.changeDynamics(grain, -1, mass=self.profile.grain_mass, physicsClientId=client)
            pb.changeDynamics(grain, -1, activationState=pb.ACTIVATION_STATE_WAKE_UP, physicsClientId=client)
            self._frozen.discard(grain)

    def maintain_sleep(self, now: float, tool_position: FloatArray, tools: tuple[int, ...] = ()) -> None:
        """Put the bowl's grains to sleep (frozen, with ``freeze``, but none that ``tools`` touch) once
        they have been still and the spoon is away."""
        if now + 1e-9 < self._next_sleep_check or not self.grains:
            return
        self._next_sleep_check = now + _SLEEP_CHECK_PERIOD
        if self.spoon_near(tool_position):
            self._still_checks = 0
            return
        grains = [g for g in self.grains if g not in self._frozen]
        if not grains:
            return
        in_bowl = self.in_bowl(self.positions(grains))
        if not in_bowl.any():
            return
        if np.any(self._speeds(grains)[in_bowl] > _STILL_SPEED):
            self._still_checks = 0
            return
        self._still_checks += 1
        if self._still_checks >= _STILL_CHECKS:
            resting = [g for g, keep in zip(grains, in_bowl, strict=True) if keep]
            if self.freeze:
                touched = self._touched(tools)
                for grain in (g for g in resting if g not in touched):
                    self._freeze(grain)
            else:
                self._force_sleep(resting)
            self._still_checks = 0

    def _force_sleep(self, grains: list[int] | None = None) -> None:
        for grain in self.grains if grains is None else grains:
            pb.changeDynamics(
                grain, -1, activationState=pb.ACTIVATION_STATE_SLEEP, physicsClientId=self._client
            )
