"""Portion-control trials in the sim: scoop at Eq. 3's constant speed V, stop when a measure passes a
threshold, lift, weigh (the portion-control paper's Sec. 5 procedure).

A :class:`PortionRig` is one fresh sim world of one food: the spoon camera's empty-spoon references
(the head mask for 2D, pcd_init for 3D) taken above the bowl once, then scoop after scoop. Each scoop
is the demonstrated scoop made a level drag (``level_drag_demo``) and re-timed to V
(``constant_speed_demo``, as the feed flow does), followed with the sim's IK at the control loop's
60 Hz, with the spoon camera's RGB-D at the flow's portion rate. Every frame gets both measures (2D
food area, 3D food volume). A threshold on one of them, inside the collection window (the flow
arms no stop before the insertion ends: ``PortionWatch.armed_from_s``), stops the scoop; the spoon
lifts as the flow lifts it (``lift_after_stop``), the true grams on the spoon are read above the bowl,
and the spoon is tipped out over the bowl. Used by bench/fit_portion.py (the calibrations) and the
``s2-tables`` evaluation (the paper's Tables 1-2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from feedd.config import load_config
from feedd.drivers.protocol import Driver, DriverOptions, Frame
from feedd.errors import BadInput
from feedd.motion.rotations import pose_matrix
from feedd.motion.scoop import (
    ScoopDemo,
    ScoopReplay,
    StoppableScoopGoal,
    collection_window,
    constant_speed_demo,
    level_drag_demo,
    lift_after_stop,
    load_scoop_demo,
)
from feedd.vision.portion import (
    EmptySpoonCloud,
    SpoonHeadMask,
    cylinder_in_camera,
    empty_spoon_cloud,
    food_area,
    food_volume,
    spoon_head_mask,
)
from sim.spoon_dataset import SpoonPoses

TICK_S = 1.0 / 60.0  # the control loop's tick

# One frame's (s into the scoop, area px, volume cm3, true grams on the spoon, spoon tilt deg).
SeriesRow = tuple[float, float, float, float, float]


@dataclass
class Trial:
    seed: int
    index: int
    trigger: str  # "2d" or "3d": which measure the threshold was on; "run" for a whole scoop
    threshold: float
    stopped: bool
    area_px: float  # at the stop (or the largest seen, when it ran to its end)
    volume_cm3: float
    grams: float  # true grams on the lifted spoon above the bowl
    stop_s: float  # s into the scoop
    speed_mps: float = 0.0
    armed_area_px: tuple[float, float] = (math.nan, math.nan)  # least and most seen while armed
    armed_volume_cm3: tuple[float, float] = (math.nan, math.nan)


class PortionRig:
    """One sim world of one food, with the spoon camera's empty-spoon references; ``scoop`` is a trial.

    Use as ``async with PortionRig(food, seed, rate_hz) as rig:``."""

    def __init__(self, food: str, seed: int, rate_hz: float) -> None:
        self.food, self.seed, self.rate_hz = food, seed, rate_hz
        self._driver: Driver | None = None
        self.head: SpoonHeadMask | None = None
        self.cloud: EmptySpoonCloud | None = None
        self.poses: SpoonPoses | None = None
        self.rng = np.random.default_rng(seed)
        self._count = 0

    @property
    def driver(self) -> Driver:
        assert self._driver is not None, "use the rig inside `async with`"
        return self._driver

    async def __aenter__(self) -> PortionRig:
        from sim.driver import create_driver
        from sim.scoop_demo import move_to_pose
        from sim.spoon_dataset import check_poses, collector_settings, hold

        portion = load_config(environ={}).vision.portion
        self.poses, _ = check_poses(self.food)
        options = DriverOptions(realtime=False, seed=self.seed, settings=collector_settings(self.food))
        self._driver = driver = await create_driver(options)
        try:
            camera = driver.cameras["spoon"]
            await driver.arm.enable()
            await move_to_pose(driver, self.poses.above_bowl, 1.5)
            await hold(driver, 0.3)
            camera.set_rate(self.rate_hz)
            empty = await self._capture(driver.clock.now())
            camera.set_rate(0.0)
            if empty.depth is None:
                raise BadInput("the sim's spoon camera gave no depth")
            kin = driver.arm.kinematics
            tool = kin.tool_pose(driver.arm.joint_state().positions)
            cylinder = cylinder_in_camera(
                portion.cylinder_center_in_tool,
                (0.0, 0.0, 1.0),
                portion.cylinder_radius_m,
                portion.cylinder_height_m,
                np.linalg.inv(tool) @ empty.camera_pose,
            )
            self.head = spoon_head_mask(empty.rgb)
            self.cloud = empty_spoon_cloud(empty.depth, empty.intrinsics, cylinder)
        except BaseException:
            await driver.close()
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        driver, self._driver = self._driver, None
        if driver is not None:
            try:
                driver.cameras["spoon"].set_rate(0.0)
            finally:
                await driver.close()  # the physics process never outlives the rig

    async def _capture(self, after: float) -> Frame:
        camera = self.driver.cameras["spoon"]
        while True:
            frame = camera.latest()
            if frame is not None and frame.stamp > after:
                return frame
            await self.driver.clock.advance(TICK_S)

    def scoop_point(self) -> np.ndarray:
        from sim.spoon_dataset import scoop_point

        assert self.poses is not None
        return scoop_point(self.poses, self.rng)

    async def scoop(
        self,
        trigger: str,
        threshold: float,
        speed_mps: float,
        point: np.ndarray | None = None,
        series: list[SeriesRow] | None = None,
        demo: ScoopDemo | None = None,
    ) -> Trial:
        """One trial: a scoop at ``speed_mps`` stopping once the ``trigger`` measure ("2d" px, "3d"
        cm3, "run" never) reaches ``threshold`` while armed; then lift, weigh, tip out."""
        from sim.ik import solve_pose
        from sim.scoop_demo import move_to_pose
        from sim.spoon_dataset import hold, tipped

        if trigger not in ("2d", "3d", "run"):
            raise BadInput(f"trigger must be 2d, 3d or run, got {trigger!r}")
        assert self.poses is not None and self.head is not None and self.cloud is not None
        driver = self.driver
        kin = driver.arm.kinematics
        camera = driver.cameras["spoon"]
        demo = demo or constant_speed_demo(level_drag_demo(load_scoop_demo()), speed_mps)
        armed_from, armed_until = collection_window(demo)
        point = self.scoop_point() if point is None else point
        replay = ScoopReplay(demo, point, 1.0)
        goal = StoppableScoopGoal(replay)
        index, self._count = self._count, self._count + 1
        q = await move_to_pose(driver, pose_matrix(*replay.start_pose()), 1.5)
        armed_areas: list[float] = []
        armed_volumes: list[float] = []
        best_area = best_volume = 0.0
        stop_area = stop_volume = math.nan
        camera.set_rate(self.rate_hz)
        start = last_stamp = driver.clock.now()
        goal(start)
        try:
            while not goal.finished(driver.clock.now()):
                position, quaternion = goal(driver.clock.now())
                q = solve_pose(kin, pose_matrix(position, quaternion), q, max_iterations=30, strict=False)
                driver.arm.command_joints(q)
                await driver.clock.advance(TICK_S)
                frame = camera.latest()
                if frame is None or frame.stamp <= last_stamp or frame.depth is None:
                    continue
                last_stamp = frame.stamp
                area = float(food_area(frame.rgb, self.head))
                try:
                    volume = food_volume(frame.depth, self.cloud)
                except BadInput:
                    volume = math.nan
                armed = armed_from <= goal.schedule_time(frame.stamp) <= armed_until
                if armed:
                    armed_areas.append(area)
                    armed_volumes.append(float(np.nan_to_num(volume)))
                best_area, best_volume = max(best_area, area), max(best_volume, float(np.nan_to_num(volume)))
                if series is not None and driver.truth is not None:
                    tilt = float(np.degrees(np.arccos(np.clip(kin.tool_pose(q)[2, 2], -1, 1))))
                    series.append((frame.stamp - start, area, volume, driver.truth.grams_on_spoon(), tilt))
                measure = {"2d": area, "3d": volume, "run": -math.inf}[trigger]
                if armed and not goal.stopped and measure >= threshold:
                    goal.stop(driver.clock.now(), "threshold")
                    stop_area, stop_volume = area, volume
        finally:
            camera.set_rate(0.0)
        if goal.stopped:
            tool = kin.tool_pose(driver.arm.joint_state().positions)
            turn, rise = lift_after_stop(tool[:3, 3], demo)
            await move_to_pose(driver, pose_matrix(*turn), 1.0)
            await move_to_pose(driver, pose_matrix(*rise), 1.0)
        else:
            stop_area, stop_volume = best_area, best_volume
        await move_to_pose(driver, self.poses.above_bowl, 1.0)
        await hold(driver, 0.5)
        grams = float(driver.truth.grams_on_spoon()) if driver.truth is not None else math.nan
        stop_s = (goal.stopped_at - start) if goal.stopped_at is not None else replay.duration
        await move_to_pose(driver, tipped(self.poses.above_bowl), 1.0)
        await hold(driver, 0.6)
        await move_to_pose(driver, self.poses.above_bowl, 1.0)

        def span(values: list[float]) -> tuple[float, float]:
            return (min(values), max(values)) if values else (math.nan, math.nan)

        return Trial(
            self.seed,
            index,
            trigger,
            threshold,
            goal.stopped,
            stop_area,
            stop_volume,
            grams,
            stop_s,
            speed_mps,
            span(armed_areas),
            span(armed_volumes),
        )


def describe(trial: Trial) -> str:
    """One line for a log: what the trial did and weighed."""
    return (
        f"seed {trial.seed} scoop {trial.index:2d} {trial.trigger:3s} threshold {trial.threshold:7.2f} "
        f"at {1000 * trial.speed_mps:.0f} mm/s: {'stopped' if trial.stopped else 'ran out'} at "
        f"{trial.stop_s:5.2f} s, area {trial.area_px:6.0f} px, volume {trial.volume_cm3:5.2f} cm3 -> "
        f"{trial.grams:5.2f} g"
    )
