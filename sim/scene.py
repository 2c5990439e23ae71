"""The simulated world: table, bowl and food, the arm with its spoon, the person, the cameras.

A SimWorld lives in the physics process (sim/physics_process.py) and is touched by nothing else. ``advance``
steps physics at 240 Hz up to the clock time, applying the latest joint target each substep,
moving the head, rendering the cameras that are due and watching for the bite.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from feedd.drivers.protocol import FloatArray
from sim import world
from sim.arm import ArmBody, ArmSlots
from sim.cameras import CameraSchedule, CameraSlot, CameraSpec, render
from sim.cup import Cup, CupTruth
from sim.food import FOOD_PROFILES, Food
from sim.furniture import configure_physics, create_bowl, create_table
from sim.objects import WORKSPACE_CAMERA_EYE, WORKSPACE_CAMERA_TARGET, ObjectTruth, TableObjects
from sim.person import BiteWatcher, MouthScript, Person, head_motion
from sim.settings import SimSettings

SUBSTEP = 1.0 / world.PHYSICS_HZ
_WATCH_EVERY = 4  # substeps between head moves, bite checks and grain-sleep checks (60 Hz)


@dataclass(frozen=True)
class TruthSnapshot:
    mouth_position: FloatArray
    grams_on_spoon: float
    grams_eaten: float
    bites: int
    stamp: float
    objects: tuple[ObjectTruth, ...] = ()  # the table's objects where they are (evaluation only)
    cup: CupTruth | None = None  # the drinking cup and its drink (evaluation only)


@dataclass
class StepCost:
    """Wall time spent in the world, by kind, for the benchmark."""

    physics: list[float] = field(default_factory=list)
    renders: dict[str, list[float]] = field(default_factory=dict)

    def clear(self) -> None:
        self.physics.clear()
        self.renders.clear()


class RealtimePacer:
    """Keeps sim time from running ahead of wall time; never bursts to catch up after a stall."""

    _MAX_LAG = 0.1  # s: further behind than this, re-anchor instead of racing

    def __init__(self) -> None:
        self._anchor: tuple[float, float] | None = None

    def wait(self, sim_time: float) -> None:
        wall = time.monotonic()
        if self._anchor is None:
            self._anchor = (wall, sim_time)
            return
        due = self._anchor[0] + (sim_time - self._anchor[1])
        if due > wall:
            time.sleep(due - wall)
        elif wall - due > self._MAX_LAG:
            self._anchor = (wall, sim_time)


def scene_camera_spec(settings: SimSettings) -> CameraSpec:
    cam = settings.scene_camera
    return CameraSpec(
        "scene", cam.width, cam.height, cam.vertical_fov_deg, near=0.05, far=3.0, with_depth=True
    )


def workspace_camera_spec(settings: SimSettings) -> CameraSpec:
    cam = settings.workspace_camera
    return CameraSpec(
        "workspace", cam.width, cam.height, cam.vertical_fov_deg, near=0.05, far=3.0, with_depth=True
    )


def spoon_camera_spec(settings: SimSettings) -> CameraSpec:
    cam = settings.spoon_camera
    # The bowl is 9 cm from the lens; a 1 cm near plane keeps depth precision where it matters. Depth
    # is portion control's 3D volume (TinyRenderer computes the buffer anyway: it costs a copy).
    return CameraSpec(
        "spoon", cam.width, cam.height, cam.vertical_fov_deg, near=0.01, far=1.5, with_depth=cam.depth
    )


class SimWorld:
    def __init__(
        self,
        settings: SimSettings,
        seed: int,
        arm_slots: ArmSlots,
        camera_slots: dict[str, CameraSlot],
        realtime: bool,
    ) -> None:
        self.settings = settings
        self.client = pb.connect(pb.DIRECT)
        configure_physics(self.client)
        rng = np.random.default_rng(seed)
        create_table(self.client)
        self.bowl = create_bowl(self.client)
        profile = FOOD_PROFILES[settings.food]
        count = profile.count if settings.grain_count is None else settings.grain_count
        self.food = Food(self.client, profile, count, seed)
        self.objects = TableObjects(self.client, settings.objects)
        self.foods = (self.food, *self.objects.foods)  # the feeding bowl's and the other bowls' food
        for food in self.foods:
            food.freeze = settings.freeze_far_grains
        self.cup = Cup(self.client, ml=settings.drink_ml) if settings.cup else None
        self.arm = ArmBody(self.client, arm_slots)
        self.person = Person(self.client, head_motion(settings.head_motion, rng), MouthScript(settings.mouth))
        self._settings_lips_on_rim = settings.lips_on_rim
        self._lips_on_rim = False
        self.bites = BiteWatcher(settings.bite_reach, settings.bite_dwell, settings.bite_still_speed)
        self.bite_count = 0
        self._camera_slots = camera_slots
        self._schedules = {name: CameraSchedule(slot) for name, slot in camera_slots.items()}
        self._scene_pose = world.look_at_pose(world.SCENE_CAMERA_EYE, world.SCENE_CAMERA_TARGET)
        self._fixed_camera_poses = {
            "scene": self._scene_pose,
            "workspace": world.look_at_pose(WORKSPACE_CAMERA_EYE, WORKSPACE_CAMERA_TARGET),
        }
        self._pacer = RealtimePacer() if realtime else None
        self._steps = 0
        self.clock_time = 0.0
        self.cost: StepCost | None = None
        self._tool_pose = self.arm.tool_pose()
        # What can touch the person: the arm with its fingers, the spoon, the cup.
        self._touching = (self.arm.body, self.arm.spoon, *(() if self.cup is None else (self.cup.body,)))
        self._contact_peak = 0.0  # N, since the start of this advance
        self.truth = self._snapshot()
        self._render_due()

    @property
    def physics_time(self) -> float:
        return self._steps * SUBSTEP

    def advance(self, dt: float) -> None:
        if not math.isfinite(dt) or dt < 0:
            raise ValueError(f"advance needs a finite dt >= 0, got {dt!r}")
        self.clock_time += dt
        self._contact_peak = 0.0
        # Physics never runs ahead of the clock, so every stamp is <= now() (1 ns for rounding).
        while (self._steps + 1) * SUBSTEP <= self.clock_time + 1e-9:
            self._substep()
        self.truth = self._snapshot()

    def _substep(self) -> None:
        self.arm.pre_step(SUBSTEP)
        started = time.perf_counter()
        pb.stepSimulation(physicsClientId=self.client)
        if self.cost is not None:
            self.cost.physics.append(time.perf_counter() - started)
        self._steps += 1
        now = self.physics_time
        force = self.person.contact_force(self._touching)
        self._contact_peak = max(self._contact_peak, force)
        self.arm.post_step(now, self._contact_peak)
        if self._steps % _WATCH_EVERY == 0:
            self._watch(now)
        self._render_due()
        if self._pacer is not None:
            self._pacer.wait(now)

    def _watch(self, now: float) -> None:
        self._tool_pose = self.arm.spoon_pose()  # the spoon where it is: in the hand or in its holder
        spoon = self._tool_pose[:3, 3]
        if self.cup is not None and self._settings_lips_on_rim:
            self._lips_on_rim = self.cup.lips_on_rim(self.person.mouth_position(), self._lips_on_rim)
        self.person.update(now, spoon, self._lips_on_rim)
        if self.bites.update(now, spoon, self.person.mouth_position()):
            for food in self.foods:
                food.eat(food.on_spoon(self._tool_pose))
            self.bite_count += 1
        for food in self.foods:
            food.maintain_freeze(now, self._tool_pose, self._touching)
            food.maintain_sleep(now, spoon, self._touching)
        if self.cup is not None:
            self.cup.update(now, self.person.head_pose(), self.person.mouth_position())

    def _render_due(self) -> None:
        now = self.physics_time
        for name, schedule in self._schedules.items():
            if not schedule.due(now):
                continue
            started = time.perf_counter()
            fixed = self._fixed_camera_poses.get(name)
            pose = fixed if fixed is not None else self.arm.spoon_camera_pose()
            frame = render(self.client, schedule.slot.spec, pose, now, schedule.next_sequence())
            schedule.slot.publish(frame)
            if self.cost is not None:
                self.cost.renders.setdefault(name, []).append(time.perf_counter() - started)

    def _snapshot(self) -> TruthSnapshot:
        return TruthSnapshot(
            mouth_position=self.person.mouth_position(),
            grams_on_spoon=sum(food.grams_on_spoon(self._tool_pose) for food in self.foods),
            grams_eaten=sum(food.grams_eaten for food in self.foods),
            bites=self.bite_count,
            stamp=self.physics_time,
            objects=self.objects.truth(),
            cup=None if self.cup is None else self.cup.truth(),
        )

    def tool_pose(self) -> FloatArray:
        """The world arm's tool pose now (for tests and scripts: compare with the kinematic model)."""
        return self.arm.tool_pose()

    def close(self) -> None:
        if pb.isConnected(self.client):
            pb.disconnect(self.client)
