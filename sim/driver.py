"""The PyBullet driver factory, registered as ``feedd.drivers: pybullet = sim.driver:create_driver``.

``create_driver`` validates ``options.settings`` strictly, starts the physics thread and returns a
Driver whose arm, cameras, clock and ground truth read and write the engine's slots.
``extras["close"]`` (async) stops the thread; ``extras["food"]`` names the food in the bowl;
``extras["engine"]`` is the SimEngine, for tests and evaluation scripts that need to reach into the
world (``await engine.run(lambda world: ...)``); ``extras["faults"]`` injects named faults
(sim/faults.py). The arm's command watchdog runs in a thread of the engine, on wall time.
"""

from __future__ import annotations

import asyncio
import functools
import math

import numpy as np

from feedd.drivers.protocol import Driver, DriverError, DriverOptions, FloatArray
from sim.arm import SimArm
from sim.cameras import SimCamera
from sim.engine import SimEngine
from sim.faults import SimFaults
from sim.kinematics import shared_kinematics
from sim.objects import ObjectTruth
from sim.scene import TruthSnapshot
from sim.settings import parse_settings

DRIVER_NAME = "pybullet"


class SimClock:
    """Sim time: it moves only inside ``advance`` (paced to wall time when the driver is real-time)."""

    def __init__(self, engine: SimEngine) -> None:
        self._engine = engine

    def now(self) -> float:
        return self._engine.now()

    async def advance(self, dt: float) -> None:
        if not math.isfinite(dt) or dt < 0:
            raise DriverError(f"advance needs a finite dt >= 0 s, got {dt!r}")
        await self._engine.advance(dt)


class SimTruth:
    """GroundTruth from the world, as of the end of the latest ``advance``."""

    def __init__(self, engine: SimEngine) -> None:
        self._engine = engine

    def snapshot(self) -> TruthSnapshot:
        return self._engine.truth()

    def mouth_position(self) -> FloatArray:
        return self._engine.truth().mouth_position.copy()

    def grams_on_spoon(self) -> float:
        return self._engine.truth().grams_on_spoon

    def grams_eaten(self) -> float:
        return self._engine.truth().grams_eaten

    def bites(self) -> int:
        return self._engine.truth().bites

    def objects(self) -> tuple[ObjectTruth, ...]:
        """The table's objects where they really are: for evaluation, never for a decision."""
        return self._engine.truth().objects


@functools.lru_cache(maxsize=1)
def home_joints() -> tuple[float, ...]:
    from sim.world import taught_poses

    return tuple(float(v) for v in taught_poses().home_joints)


async def create_driver(options: DriverOptions) -> Driver:
    settings = parse_settings(options.settings)
    kinematics = shared_kinematics()
    start = np.array(settings.start_joints if settings.start_joints is not None else home_joints())
    engine = SimEngine(settings, options.seed, options.realtime, start)
    try:
        await engine.started()
    except BaseException:
        engine.close()
        raise

    async def close() -> None:
        await asyncio.to_thread(engine.close)

    return Driver(
        name=DRIVER_NAME,
        arm=SimArm(engine.arm_slots, kinematics, engine.health, engine.now, engine.watchdog),
        cameras={name: SimCamera(slot, engine.health) for name, slot in engine.camera_slots.items()},
        clock=SimClock(engine),
        truth=SimTruth(engine),
        extras={
            "close": close,
            "engine": engine,
            "food": settings.food,
            "faults": SimFaults(engine.arm_slots, engine.camera_slots),
        },
    )
