"""The PyBullet driver factory, registered as ``feedd.drivers: pybullet = sim.driver:create_driver``.

``create_driver`` validates ``options.settings`` strictly, starts the physics process and returns a
Driver whose arm, cameras, clock and ground truth read and write the engine's slots.
``driver.close()`` stops the process; ``driver.info`` names the food, the tools and the spoon holder;
``driver.sim`` is a SimHandle: ``.engine`` the SimEngine, for tests and evaluation scripts that need
to reach into the world with named operations (``await engine.run(operations.tool_pose)``, see
sim/operations.py), ``.faults`` injects named faults (sim/faults.py). The arm's command watchdog runs
in a thread of the daemon, on wall time.

The world's process starts from a fork server (multiprocessing's "forkserver"): a script that creates
this driver must keep its top-level code under ``if __name__ == "__main__":``, as multiprocessing
requires; feedd's own commands, pytest and the benches do.
"""

from __future__ import annotations

import asyncio
import functools
import math
from dataclasses import dataclass

import numpy as np

from feedd.drivers.protocol import Driver, DriverError, DriverInfo, DriverOptions, FloatArray
from sim.arm import SimArm
from sim.cameras import SimCamera
from sim.engine import SimEngine
from sim.faults import SimFaults
from sim.kinematics import shared_kinematics
from sim.objects import ObjectTruth
from sim.scene import TruthSnapshot
from sim.settings import parse_settings
from sim.taught_poses import taught_poses
from sim.tools import spoon_holder_pose, tool_frames

DRIVER_NAME = "pybullet"


@dataclass(frozen=True)
class SimHandle:
    """``Driver.sim`` of this driver: the world's engine and its fault injections."""

    engine: SimEngine
    faults: SimFaults


def sim_handle(driver: Driver) -> SimHandle:
    """The SimHandle of a sim driver; DriverError for any other driver."""
    if not isinstance(driver.sim, SimHandle):
        raise DriverError(f"not a PyBullet sim driver: {driver.name!r} has no sim handle")
    return driver.sim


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
        info=DriverInfo(
            tools=tool_frames(), food=settings.food, spoon_holder=spoon_holder_pose(), simulated=True
        ),
        sim=SimHandle(engine, SimFaults(engine.arm_slots, engine.camera_slots)),
        closer=close,
    )
