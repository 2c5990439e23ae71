"""Spoon-camera images from the real sim, each with the true grams on the spoon.

The data that fits the spoon check (bench/fit_spoon.py, feedd eval s1-classifiers) and tests it on
rendered frames. Every image is taken through the driver's spoon camera with the spoon where the
controller looks at it:

- placed: k grains from the top of the pile dropped into the spoon's bowl around a random spot,
  settled, photographed above the bowl, then put back where they came from (about half a second of
  wall time each: the pile sleeps, only the k grains move);
- scooped: the demonstrated scoop replayed at 1/5 speed at a random point of the scoop rectangle and
  lifted above the bowl, as the controller does (about 20 s each: the grains near the spoon are
  awake), then tipped out over the bowl and photographed again, empty;
- empty: the empty spoon above the bowl and in front of the mouth (where the controller watches for
  the bite to be taken).
- real scoops (``real_scoop``, what the fitted spoon models come from): a scoop as the flow makes it,
  imaged above the bowl after the lift and in front of the mouth, then tipped out and imaged again
  above the bowl and at the mouth. ``python -m sim.spoon_dataset --foods rice peanuts peas --seeds 1
  --scoops 10`` collects them in two worker processes, one file per food and seed, into the cache
  (feedd/eval/spoon_data.py: ~/.cache/feedd/spoon_scoops); an existing file is not collected again.

The check poses are jittered by about a centimetre and a few degrees: a motion ends near its goal,
not on it. Everything is seeded.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from feedd.drivers.protocol import Driver, DriverError, FloatArray, Frame
from feedd.motion.scoop import ScoopDemo, load_scoop_demo
from sim import operations
from sim.engine import SimEngine
from sim.ik import solve_pose
from sim.scene import SUBSTEP, SimWorld
from sim.scoop_demo import move_to_pose, replay_demo, tool_rotation
from sim.spoon import BOWL_REGION_UPPER, SPOON_BOXES

SampleKind = Literal["placed", "scooped", "tipped", "empty"]
Where = Literal["above_bowl", "mouth"]

# A heaped spoon of each food; placed samples draw 1..this many grains. Rice: 35-40 grains are about
# 5 g (sim/food.py); peanuts: a replayed scoop lifted up to 17 (7.7 g).
FULL_SPOON_GRAINS = {"rice": 40, "peanuts": 18}

# The spoon bowl's floor (the first of sim/spoon.py's boxes) in the tool frame: grains are laid on it,
# upper layers reaching wider up the 45 degree side walls.
_FLOOR_HALF = SPOON_BOXES[0].half_extents[:2]
_WALL_TOP_Y = float(BOWL_REGION_UPPER[1])  # the side walls' top edges, where "on the spoon" ends
_CAPTURE_RATE_HZ = 10.0  # any rate > 0: a camera that is switched on renders at the next substep
_TIP_PITCH = math.radians(100.0)  # past upside down: the grains fall out over the bowl


@dataclass(frozen=True, eq=False)
class SpoonSample:
    kind: SampleKind
    where: Where
    grams: float  # true grams on the spoon when the image was taken
    grains: int
    rgb: NDArray[np.uint8]
    scoop: int = -1  # which real scoop the image belongs to (its images stay on one side of a split)


@dataclass(frozen=True, eq=False)
class SpoonPoses:
    """Tool poses (4x4, base frame) of the spoon check, from the controller's config."""

    calibration: FloatArray  # over the light table, for the empty-spoon calibration image
    above_bowl: FloatArray  # where the scoop is checked
    mouth: FloatArray  # in front of the mouth, where the bite is watched for
    scoop_centre: FloatArray  # the food surface at the centre of the scoop rectangle (m)
    scoop_rectangle: tuple[float, float]  # long side, short side (m)
    scoop_yaw: float  # direction of the long side (rad)


@dataclass(frozen=True)
class CollectionPlan:
    placed: int = 100  # placed grains, checked above the bowl
    placed_at_mouth: int = 30  # placed grains in front of the mouth (before the bite)
    empty: int = 40  # the empty spoon above the bowl
    empty_at_mouth: int = 40  # the empty spoon in front of the mouth (after the bite)
    scoops: int = 3  # about 25 s of wall time each
    max_grains: int | None = None  # default: FULL_SPOON_GRAINS of the food
    settle_s: float = 0.4  # sim time for placed grains to come to rest (about a hundred physics steps)
    # The planner calls a goal reached within 5 mm and 2 degrees (feedd/motion/planner.py Tolerance).
    jitter_m: float = 0.005
    jitter_rad: float = math.radians(2.0)
    scoop_slowdown: float = 5.0  # the feeding paper's 1/5 speed
    max_sink_m: float = 0.0075  # real scoops: up to three of the flow's 2.5 mm steps below the surface
    to_mouth_s: float = 3.0  # real scoops: about the flow's 0.5 m at 0.15 m/s, so loose grains roll off


@dataclass(frozen=True, eq=False)
class SpoonDataset:
    food: str
    calibration_rgb: NDArray[np.uint8]  # the empty spoon at the calibration pose
    samples: tuple[SpoonSample, ...]
    wall_s: float  # how long the collection took

    def grams(self) -> FloatArray:
        return np.array([s.grams for s in self.samples])

    def images(self) -> list[NDArray[np.uint8]]:
        return [s.rgb for s in self.samples]


@dataclass(frozen=True)
class GrainLoan:
    """Grains lifted off the pile, and where they lay, so they can go back."""

    grains: tuple[int, ...]
    positions: FloatArray
    orientations: FloatArray


def collector_settings(food: str) -> dict[str, object]:
    """Sim settings for a collection: cameras off (the collector renders the spoon camera itself), and
    no bites: the spoon waits in front of the mouth for longer than the bite's dwell, and a bite would
    eat the placed grains."""
    return {
        "food": food,
        "scene_camera": {"rate_hz": 0.0},
        "spoon_camera": {"rate_hz": 0.0},
        "bite_reach": 0.001,
    }


def engine_of(driver: Driver) -> SimEngine:
    from sim.driver import sim_handle  # here: sim.driver imports much of sim

    return sim_handle(driver).engine


async def capture_spoon(driver: Driver) -> Frame:
    """One fresh spoon-camera frame: the camera renders at the next physics substep, then stops."""
    camera = driver.cameras["spoon"]
    before = driver.clock.now()
    camera.set_rate(_CAPTURE_RATE_HZ)
    try:
        await driver.clock.advance(SUBSTEP)
        frame = camera.latest()
    finally:
        camera.set_rate(0.0)
    if frame is None or frame.stamp <= before:
        raise DriverError("the spoon camera gave no fresh frame")
    return frame


async def hold(driver: Driver, seconds: float, tick: float = 0.02) -> None:
    for _ in range(max(1, round(seconds / tick))):
        await driver.clock.advance(tick)


def jittered(pose: FloatArray, rng: np.random.Generator, offset_m: float, angle_rad: float) -> FloatArray:
    """``pose`` moved by up to ``offset_m`` per axis and turned by up to ``angle_rad`` about a random axis."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(0.0, angle_rad)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    turn = np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)
    out = np.array(pose, dtype=float)
    out[:3, :3] = turn @ out[:3, :3]
    out[:3, 3] += rng.uniform(-offset_m, offset_m, size=3)
    return out


def spoon_spots(grain_radius: float, layers: int = 4) -> FloatArray:
    """Grain centres (tool frame) that fill the spoon's bowl in layers without overlapping: a grid on
    the floor, each layer offset by half a grain and reaching wider up the 45 degree side walls."""
    spacing = 2.05 * grain_radius
    spots: list[list[float]] = []
    for layer in range(layers):
        z = grain_radius + 0.0005 + layer * 1.8 * grain_radius
        half_x = _FLOOR_HALF[0] - grain_radius
        # A sphere touching a 45 degree wall through (y = floor half, z = 0) has |y| = half + z - r*sqrt(2);
        # above the walls' top edge a grain would roll off.
        half_y = min(_FLOOR_HALF[1] + z - grain_radius * math.sqrt(2.0), _WALL_TOP_Y - grain_radius)
        shift = 0.5 * spacing * (layer % 2)
        for x in np.arange(-half_x, half_x + 1e-9, spacing) + shift:
            for y in np.arange(-half_y, half_y + 1e-9, spacing) + shift:
                if abs(x) <= half_x + 1e-9 and abs(y) <= half_y + 1e-9:
                    spots.append([float(x), float(y), z])
    return np.array(spots)


def choose_spots(spots: FloatArray, count: int, rng: np.random.Generator) -> FloatArray:
    """``count`` spots heaped round a random point: nearest first, a random cost per layer deciding
    between a spread single layer and a heap."""
    centre = np.array(
        [rng.uniform(-_FLOOR_HALF[0], _FLOOR_HALF[0]), rng.uniform(-_FLOOR_HALF[1], _FLOOR_HALF[1])]
    )
    height_cost = rng.uniform(0.5, 4.0)  # metres of floor distance one metre of height is worth
    cost = (
        np.hypot(*(spots[:, :2] - centre).T) + height_cost * spots[:, 2] + rng.uniform(0, 0.002, len(spots))
    )
    return spots[np.argsort(cost)[:count]]


def lift_onto_spoon(world: SimWorld, count: int, seed: int) -> GrainLoan:
    """Move the ``count`` highest grains in the bowl into the spoon's bowl, heaped as ``seed`` draws
    (a named operation: it runs in the physics process)."""
    rng = np.random.default_rng(seed)
    food = world.food
    positions = food.positions()
    in_bowl = np.flatnonzero(food.in_bowl(positions))
    top = in_bowl[np.argsort(-positions[in_bowl, 2])][:count]
    radius = food.profile.grain_radius
    spots = choose_spots(spoon_spots(radius), len(top), rng)
    tool = world.tool_pose()
    grains = tuple(food.grains[i] for i in top)
    food.thaw(list(grains))
    orientations = []
    for grain, spot in zip(grains, spots, strict=True):
        orientations.append(pb.getBasePositionAndOrientation(grain, physicsClientId=world.client)[1])
        where = tool[:3, :3] @ spot + tool[:3, 3]
        pb.resetBasePositionAndOrientation(grain, where.tolist(), [0, 0, 0, 1], physicsClientId=world.client)
        pb.resetBaseVelocity(grain, [0, 0, 0], [0, 0, 0], physicsClientId=world.client)
        pb.changeDynamics(
            grain, -1, activationState=pb.ACTIVATION_STATE_WAKE_UP, physicsClientId=world.client
        )
    return GrainLoan(grains, positions[top].copy(), np.array(orientations).reshape(-1, 4))


def put_back(world: SimWorld, loan: GrainLoan) -> None:
    """Return lent grains to where they lay in the pile, asleep (a named operation). The pile stood
    still (asleep or frozen) while they were away, so their places are still free."""
    for grain, position, orientation in zip(loan.grains, loan.positions, loan.orientations, strict=True):
        if grain not in world.food.grains:
            continue
        pb.resetBasePositionAndOrientation(
            grain, position.tolist(), orientation.tolist(), physicsClientId=world.client
        )
        pb.resetBaseVelocity(grain, [0, 0, 0], [0, 0, 0], physicsClientId=world.client)
        pb.changeDynamics(grain, -1, activationState=pb.ACTIVATION_STATE_SLEEP, physicsClientId=world.client)


def scoop_point(poses: SpoonPoses, rng: np.random.Generator) -> FloatArray:
    """Uniform in the scoop rectangle (the feeding paper's 6 cm x 3 cm), like the controller's policy."""
    along, across = rng.uniform(-0.5, 0.5, size=2) * np.array(poses.scoop_rectangle)
    c, s = math.cos(poses.scoop_yaw), math.sin(poses.scoop_yaw)
    return np.asarray(poses.scoop_centre, dtype=float) + np.array(
        [along * c - across * s, along * s + across * c, 0.0]
    )


def tipped(pose: FloatArray, pitch: float = _TIP_PITCH) -> FloatArray:
    """``pose`` with the spoon rolled over its tip about its own y axis, keeping its heading."""
    out = np.array(pose, dtype=float)
    yaw = math.atan2(pose[1, 0], pose[0, 0])
    out[:3, :3] = tool_rotation(yaw, pitch)
    return out


class SpoonCollector:
    """Takes the samples of one food on one sim driver (cameras off; the collector switches the spoon
    camera on for each image)."""

    def __init__(self, driver: Driver, poses: SpoonPoses, plan: CollectionPlan, seed: int) -> None:
        self.driver = driver
        self.engine = engine_of(driver)
        self.poses = poses
        self.plan = plan
        self.rng = np.random.default_rng(seed)
        food = driver.info.food or "rice"
        self.food = food
        self.max_grains = plan.max_grains or FULL_SPOON_GRAINS.get(food, 20)
        self.samples: list[SpoonSample] = []
        self._where: Where | None = None  # which check pose the spoon is near

    async def _grams(self) -> tuple[float, int]:
        truth = self.driver.truth
        if truth is None:
            raise DriverError("the sim driver has no ground truth")
        grams = truth.grams_on_spoon()
        grain_grams = await self.engine.run(operations.grain_grams)
        return grams, round(grams / grain_grams)

    async def _take(self, kind: SampleKind, where: Where, scoop: int = -1) -> SpoonSample:
        frame = await capture_spoon(self.driver)
        grams, grains = await self._grams()
        sample = SpoonSample(kind, where, grams, grains, frame.rgb, scoop)
        self.samples.append(sample)
        return sample

    async def _go(self, pose: FloatArray, duration: float) -> None:
        await move_to_pose(self.driver, pose, duration)

    async def _nudge(self, pose: FloatArray, hold_s: float) -> None:
        """A jitter-sized move: command the IK solution at once and let the arm's rate limits take it
        there (a few millimetres: well inside the 0.2 s that the joints' tracking takes to settle)."""
        arm = self.driver.arm
        arm.command_joints(solve_pose(arm.kinematics, pose, arm.joint_state().positions))
        await hold(self.driver, hold_s)

    async def _near(self, where: Where) -> None:
        if self._where != where:
            await self._go(self.poses.above_bowl if where == "above_bowl" else self.poses.mouth, 1.5)
            self._where = where

    async def calibration_image(self) -> NDArray[np.uint8]:
        await self._go(self.poses.calibration, 1.5)
        self._where = None
        return (await capture_spoon(self.driver)).rgb

    def _check_pose(self, where: Where) -> FloatArray:
        base = self.poses.above_bowl if where == "above_bowl" else self.poses.mouth
        return jittered(base, self.rng, self.plan.jitter_m, self.plan.jitter_rad)

    async def placed(self, count: int, where: Where = "above_bowl") -> SpoonSample:
        await self._near(where)
        await self._nudge(self._check_pose(where), 0.2)
        loan = await self.engine.run(lift_onto_spoon, count, int(self.rng.integers(2**32)))
        await hold(self.driver, self.plan.settle_s)
        try:
            return await self._take("placed", where)
        finally:
            await self.engine.run(put_back, loan)

    async def empty(self, where: Where) -> SpoonSample:
        await self._near(where)
        await self._nudge(self._check_pose(where), 0.3)
        return await self._take("empty", where)

    async def scooped(self, demo: ScoopDemo) -> tuple[SpoonSample, SpoonSample]:
        """A real scoop checked above the bowl, then the spoon tipped out and checked again."""
        await self._go(self.poses.above_bowl, 1.0)
        await replay_demo(
            self.driver, demo, scoop_point(self.poses, self.rng), slowdown=self.plan.scoop_slowdown
        )
        await self._go(self.poses.above_bowl, 1.0)
        full = await self._take("scooped", "above_bowl")
        await self._go(tipped(self.poses.above_bowl), 1.0)
        await hold(self.driver, 0.5)
        await self._go(self.poses.above_bowl, 1.0)
        self._where = "above_bowl"
        return full, await self._take("tipped", "above_bowl")

    async def real_scoop(self, demo: ScoopDemo, index: int) -> list[SpoonSample]:
        """One scoop as the feed flow makes it, imaged where the flow looks at it, each image with the
        grams truly on the spoon: after the lift above the bowl (the flow's verify), in front of the
        mouth before the bite (what the person gets: grains may roll off on the way), then tipped out
        over the bowl and looked at again above the bowl and at the mouth (the flow's "bite taken")."""
        plan, poses = self.plan, self.poses
        await self._go(self._check_pose("above_bowl"), 1.0)
        # The flow lowers the next scoop point after a short scoop (poses.scoop_deeper_m), up to the
        # food depth: scoop at a random depth in that range too.
        point = scoop_point(poses, self.rng) - np.array([0.0, 0.0, self.rng.uniform(0.0, plan.max_sink_m)])
        await replay_demo(self.driver, demo, point, slowdown=plan.scoop_slowdown)
        await self._go(self._check_pose("above_bowl"), 1.0)
        await hold(self.driver, 0.2)
        taken = [await self._take("scooped", "above_bowl", index)]
        await self._go(self._check_pose("mouth"), plan.to_mouth_s)
        await hold(self.driver, 0.3)
        taken.append(await self._take("scooped", "mouth", index))
        await self._go(poses.above_bowl, plan.to_mouth_s)
        await self._go(tipped(poses.above_bowl), 1.0)
        await hold(self.driver, 0.5)
        await self._go(self._check_pose("above_bowl"), 1.0)
        taken.append(await self._take("tipped", "above_bowl", index))
        await self._go(self._check_pose("mouth"), plan.to_mouth_s)
        await hold(self.driver, 0.3)
        taken.append(await self._take("empty", "mouth", index))
        self._where = "mouth"
        return taken

    async def collect_scoops(
        self, count: int, demo: ScoopDemo | None = None, progress: Callable[[str], None] | None = None
    ) -> SpoonDataset:
        """``count`` real scoops (``real_scoop``): the dataset the fitted spoon models come from."""
        started = time.perf_counter()
        await self.driver.arm.enable()
        calibration = await self.calibration_image()
        demo = demo or load_scoop_demo()
        for i in range(count):
            taken = await self.real_scoop(demo, i)
            if progress:
                progress(
                    f"{self.food}: scoop {i + 1}/{count}: {taken[0].grams:.2f} g, {taken[1].grams:.2f} g"
                )
        return SpoonDataset(self.food, calibration, tuple(self.samples), time.perf_counter() - started)

    async def collect(self, progress: Callable[[str], None] | None = None) -> SpoonDataset:
        started = time.perf_counter()
        await self.driver.arm.enable()
        calibration = await self.calibration_image()
        demo = load_scoop_demo()
        for i in range(self.plan.scoops):
            full, _ = await self.scooped(demo)
            if progress:
                progress(f"{self.food}: scoop {i + 1}/{self.plan.scoops}: {full.grams:.2f} g")
        plan = self.plan
        placed: tuple[tuple[Where, int], ...] = (("above_bowl", plan.placed), ("mouth", plan.placed_at_mouth))
        for where, count in placed:
            for _ in range(count):
                await self.placed(int(self.rng.integers(1, self.max_grains + 1)), where)
            if progress:
                progress(f"{self.food}: {count} placed, {where}")
        empty: tuple[tuple[Where, int], ...] = (("above_bowl", plan.empty), ("mouth", plan.empty_at_mouth))
        for where, count in empty:
            for _ in range(count):
                await self.empty(where)
        return SpoonDataset(self.food, calibration, tuple(self.samples), time.perf_counter() - started)


# ------------------------------------------------------------------------ real scoops, in parallel


def check_poses(food: str) -> tuple[SpoonPoses, ScoopDemo]:
    """The controller's check poses and scoop for the bowl that holds ``food``: the feeding bowl (rice,
    peanuts), or the taught bowl of config poses.bowls with that food, its demo turned to its heading."""
    from feedd.config import load_config
    from feedd.flows.feed import Bowl
    from feedd.motion.delivery import DeliveryGeometry, pose_in_front
    from feedd.motion.rotations import pose_matrix

    config = load_config(environ={})
    p = config.poses
    distance = config.meal.distance_to_mouth_m
    position, quaternion = pose_in_front(
        p.delivery_fallback, distance, DeliveryGeometry(distance_to_mouth=distance)
    )
    mouth = pose_matrix(position, quaternion)
    calibration = pose_matrix(np.array(p.spoon_calibration), np.array(p.spoon_calibration_quaternion))
    # The flow's own Bowl: the feeding bowl's poses, or a taught bowl's with the demo turned to it.
    if food in ("rice", "peanuts"):
        bowl = Bowl.feeding(p, food)
    else:
        taught = next((b for b in p.bowls if b.food == food), None)
        if taught is None:
            raise DriverError(f"no taught bowl holds {food!r}")
        bowl = Bowl.taught(p, taught)
    poses = SpoonPoses(
        calibration=calibration,
        above_bowl=pose_matrix(*bowl.above),
        mouth=mouth,
        scoop_centre=bowl.scoop_centre,
        scoop_rectangle=bowl.rectangle,
        scoop_yaw=bowl.rectangle_yaw,
    )
    return poses, bowl.demo(load_scoop_demo())


def scoop_settings(food: str) -> dict[str, object]:
    """collector_settings for a real-scoop collection: a food of a taught bowl (peas) is in the second
    bowl beside the feeding bowl's rice, as in ``feedd demo --food peas``."""
    return collector_settings(food if food in ("rice", "peanuts") else "rice")


async def _collect_scoops(food: str, seed: int, scoops: int) -> tuple[SpoonDataset, str]:
    from feedd.drivers.protocol import DriverOptions
    from feedd.eval.spoon_data import camera_key
    from sim.driver import create_driver

    poses, demo = check_poses(food)
    driver = await create_driver(DriverOptions(realtime=False, seed=seed, settings=scoop_settings(food)))
    try:
        collector = SpoonCollector(driver, poses, CollectionPlan(), seed=seed)
        collector.food = food
        dataset = await collector.collect_scoops(scoops, demo)
        frame = await capture_spoon(driver)
        return dataset, camera_key(frame.intrinsics)
    finally:
        await driver.close()


def collect_scoops_to(folder: str, food: str, seed: int, scoops: int) -> str:
    """Collect ``scoops`` real scoops of ``food`` at sim ``seed`` into a file of ``folder`` (a worker:
    importable, picklable arguments); an existing file is the cache and is not collected again."""
    import asyncio

    from feedd.eval.spoon_data import ScoopImages, scoop_file

    existing = sorted(Path(folder).glob(f"{food}-*-seed{seed}-n{scoops}.npz"))
    if existing:
        return str(existing[0])
    dataset, camera = asyncio.run(_collect_scoops(food, seed, scoops))
    images = ScoopImages(
        food=food,
        seed=seed,
        camera=camera,
        calibration_rgb=dataset.calibration_rgb,
        images=np.array(dataset.images()),
        grams=dataset.grams(),
        kinds=np.array([s.kind for s in dataset.samples]),
        wheres=np.array([s.where for s in dataset.samples]),
        scoops=np.array([s.scoop for s in dataset.samples], dtype=np.int64),
        wall_s=dataset.wall_s,
    )
    path = scoop_file(Path(folder), food, seed, scoops, camera)
    images.save(path)
    return str(path)


def collect_parallel(
    folder: Path, foods: list[str], seeds: list[int], scoops: int, workers: int = 2
) -> list[str]:
    """Every (food, seed) collection in worker processes (forkserver, as the sim's own physics process
    starts), with a progress bar; the files already in ``folder`` are the cache."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from tqdm import tqdm

    jobs = [(food, seed) for seed in seeds for food in foods]
    context = multiprocessing.get_context("forkserver")
    paths = []
    with ProcessPoolExecutor(max_workers=max(1, min(workers, len(jobs))), mp_context=context) as pool:
        futures = [pool.submit(collect_scoops_to, str(folder), food, seed, scoops) for food, seed in jobs]
        for future in tqdm(as_completed(futures), total=len(futures), desc="scoop files"):
            paths.append(future.result())
    return sorted(paths)


def main() -> None:
    import argparse

    from feedd.eval.spoon_data import scoop_folder

    parser = argparse.ArgumentParser(description="Collect real sim scoops with their true grams")
    parser.add_argument("--foods", nargs="+", default=["rice", "peanuts", "peas"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--scoops", type=int, default=10, help="scoops per food and seed")
    parser.add_argument("--out", type=Path, default=None, help="default: the cache's spoon_scoops/")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    for path in collect_parallel(
        args.out or scoop_folder(), args.foods, args.seeds, args.scoops, args.workers
    ):
        print(path)


if __name__ == "__main__":
    main()
