"""A kinematic stand-in for the robot, for unit tests of the controller's logic only.

The arm follows its joint targets within the velocity limits; the spoon "fills" when it dips into the
bowl and "empties" after it has been held at the taught delivery point for a moment. There is no scene
camera, so the controller delivers to the taught fallback pose. Features are tested against the real
sim elsewhere; this only makes every state of the machine reachable in milliseconds.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import replace
from typing import Any

import numpy as np

from feedd.config import Config, load_config, parse_config
from feedd.drivers.protocol import (
    Driver,
    DriverHalted,
    DriverInfo,
    FloatArray,
    Frame,
    GripperState,
    GripResult,
    Health,
    HealthReport,
    Intrinsics,
    KinematicModel,
    ToolFrame,
    ToolName,
)
from feedd.motion.panda_model import PandaKinematics, spoon_tool_offset
from feedd.motion.scoop import ScoopDemo
from feedd.vision.synthetic import spoon_image

SPOON_GRIP_WIDTH = 0.02
# The spoon holder, as in the sim (sim/tools.py): the spoon frame level 5 cm over the table.
SPOON_HOLDER = np.array([[1.0, 0, 0, 0.16], [0, 1.0, 0, 0.36], [0, 0, 1.0, 0.05], [0, 0, 0, 1.0]])
SPOON_INTRINSICS = Intrinsics(width=160, height=120, fx=150.0, fy=150.0, cx=80.0, cy=60.0)


class FakeClock:
    def __init__(self, world: FakeWorld) -> None:
        self.t = 0.0
        self.world = world

    def now(self) -> float:
        return self.t

    async def advance(self, dt: float) -> None:
        self.t += dt
        self.world.step(dt, self.t)
        await asyncio.sleep(0)


class FakeArm:
    def __init__(self, q0: FloatArray) -> None:
        self._kin = PandaKinematics(spoon_tool_offset())
        self.q = np.array(q0, dtype=float)
        self.target = self.q.copy()
        self._halted = False
        self.halts = 0
        self.commands = 0  # joint commands taken (refused ones not counted)
        self.watchdog_s: float | None = None
        self.watchdog_tripped: str | None = None
        self._last_feed = time.monotonic()
        self._gripper = GripperState(GripResult.HOLDING, SPOON_GRIP_WIDTH, ToolName.SPOON)
        self.spoon_in_holder = False

    @property
    def kinematics(self) -> KinematicModel:
        return self._kin

    async def enable(self) -> None:
        self._halted = False
        self.watchdog_tripped = None
        self._last_feed = time.monotonic()

    def set_watchdog(self, timeout_s: float | None) -> None:
        self.watchdog_s = timeout_s or None
        self._last_feed = time.monotonic()

    def _watch(self) -> bool:
        """The fake's watchdog is checked on each call and each clock step (wall time, no thread)."""
        now = time.monotonic()
        silence = now - self._last_feed
        if self.watchdog_s is not None and not self._halted and silence > self.watchdog_s:
            self.halt()
            self.watchdog_tripped = f"watchdog: no joint command or heartbeat for {silence:.3f} s"
            return False
        return True

    def heartbeat(self) -> None:
        self._watch()
        self._last_feed = time.monotonic()

    def halt(self) -> None:
        self._halted = True
        self.halts += 1
        self.target = self.q.copy()

    @property
    def halted(self) -> bool:
        return self._halted

    def joint_state(self) -> Any:
        from feedd.drivers.protocol import JointState

        return JointState(self.q.copy(), np.zeros(7), 0.0)

    def command_joints(self, q_target: FloatArray) -> None:
        if self._halted or not self._watch():
            raise DriverHalted(self.watchdog_tripped or "halted")
        self._last_feed = time.monotonic()
        self.target = np.array(q_target, dtype=float)
        self.commands += 1

    async def grasp(self, width: float = 0.0, force: float = 20.0) -> GripperState:
        """Closing at the holder with the spoon in it takes the spoon; anywhere else closes on nothing."""
        if self._halted:
            return replace(self._gripper, result=GripResult.FAILED)
        if self._gripper.holding is None and self.spoon_in_holder and self._at_holder():
            self.spoon_in_holder = False
            self._gripper = GripperState(GripResult.HOLDING, SPOON_GRIP_WIDTH, ToolName.SPOON)
        elif self._gripper.holding is None:
            self._gripper = GripperState(GripResult.EMPTY, width)
        await asyncio.sleep(0)
        return self._gripper

    async def release(self, width: float = 0.08) -> GripperState:
        if self._halted:
            return replace(self._gripper, result=GripResult.FAILED)
        if self._gripper.holding is ToolName.SPOON:
            self.spoon_in_holder = self._at_holder()  # let go elsewhere, it falls (and is lost)
        self._gripper = GripperState(GripResult.EMPTY, width)
        await asyncio.sleep(0)
        return self._gripper

    def gripper(self) -> GripperState:
        return self._gripper

    def leave_spoon(self, *, in_holder: bool) -> None:
        """Start with the hand empty: the spoon in its holder (another flow put it away), or lost."""
        self.spoon_in_holder = in_holder
        self._gripper = GripperState(GripResult.EMPTY, 0.08)

    def _at_holder(self) -> bool:
        return bool(np.linalg.norm(self._kin.tool_pose(self.q)[:3, 3] - SPOON_HOLDER[:3, 3]) < 0.01)

    def health(self) -> HealthReport:
        if self.watchdog_tripped is not None:
            return HealthReport(Health.FAULT, self.watchdog_tripped)
        return HealthReport(Health.OK)

    def step(self, dt: float) -> None:
        self._watch()
        if self._halted:
            return
        cap = self._kin.limits.max_velocity * dt
        self.q = self.q + np.clip(self.target - self.q, -cap, cap)

    def tool(self) -> FloatArray:
        return self._kin.tool_pose(self.q)[:3, 3]


class FakeSpoonCamera:
    name = "spoon"
    intrinsics = SPOON_INTRINSICS

    def __init__(self) -> None:
        self.rate = 0.0
        self._frame: Frame | None = None
        self._next = 0.0
        self._seq = 0
        self.images = {
            False: spoon_image(160, 120, seed=1).rgb,
            True: spoon_image(160, 120, rice=1000, peanuts=300, seed=2).rgb,
        }

    def latest(self) -> Frame | None:
        return self._frame

    def set_rate(self, hz: float) -> None:
        self.rate = hz

    def health(self) -> HealthReport:
        return HealthReport(Health.OK)

    def step(self, now: float, full: bool) -> None:
        if self.rate <= 0 or now < self._next:
            return
        self._next = now + 1.0 / self.rate
        self._seq += 1
        self._frame = Frame(self.images[full], None, now, SPOON_INTRINSICS, np.eye(4), self._seq)


class FakeWorld:
    def __init__(self, config: Config) -> None:
        self.arm = FakeArm(np.array(config.poses.home_joints))
        self.spoon = FakeSpoonCamera()
        self.bowl = np.array(config.poses.bowl_scoop_center)
        self.mouth = np.array(config.poses.delivery_fallback)
        self.full = False
        self.at_mouth_since: float | None = None
        self.bites = 0

    def step(self, dt: float, now: float) -> None:
        self.arm.step(dt)
        tool = self.arm.tool()
        if np.linalg.norm(tool[:2] - self.bowl[:2]) < 0.08 and tool[2] < self.bowl[2] + 0.01:
            self.full = True
        if self.full and np.linalg.norm(tool - self.mouth) < 0.05:
            self.at_mouth_since = self.at_mouth_since if self.at_mouth_since is not None else now
            if now - self.at_mouth_since > 0.5:
                self.full = False
                self.bites += 1
        else:
            self.at_mouth_since = None
        self.spoon.step(now, self.full)


def fake_driver(config: Config) -> tuple[Driver, FakeWorld]:
    world = FakeWorld(config)
    driver = Driver(
        name="fake",
        arm=world.arm,
        cameras={"spoon": world.spoon},
        clock=FakeClock(world),
        info=DriverInfo(
            tools={ToolName.SPOON: ToolFrame(ToolName.SPOON, np.eye(4))},
            food="rice",
            spoon_holder=SPOON_HOLDER.copy(),
        ),
    )
    return driver, world


def dip_demo() -> ScoopDemo:
    """A short scoop: down into the food, along, and back up, spoon level."""
    times = np.linspace(0.0, 1.0, 21)
    x = np.linspace(-0.02, 0.02, 21)
    z = 0.03 * np.abs(np.linspace(-1.0, 1.0, 21)) - 0.008
    positions = np.stack([x, np.zeros_like(x), z], axis=1)
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (21, 1))
    return ScoopDemo(times=times, positions=positions, quaternions=quats, rate_hz=20.0)


def make_config(*, watchdog_s: float = 1.0, **meal: Any) -> Config:
    """Lockstep config for the fake. The watchdog is set long by default: these are tests of logic on
    a shared CI machine, and a scheduling hiccup must not fault them; the watchdog tests set it short."""
    config = load_config(environ={})
    data = config.model_dump(mode="json")
    data["driver"]["realtime"] = False
    data["control"]["watchdog_s"] = watchdog_s
    data["meal"].update(meal)
    return parse_config(data)
