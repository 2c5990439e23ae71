"""A meal's motions on franky-sim, no cameras: feedd's own motion code and control loop drive the plugin
through the taught poses of feedd's default config, as the feed flow does (home, above the bowl, the
scoop replay, the lift, the stand-off in front of the taught mouth, home).

Every control tick the measured joint velocities are held to the plugin's limits and the measured tool
point to feedd's workspace; every motion must end REACHED with the measured pose within the planner's
tolerance. A halt from another thread mid-motion must end the motion and stop the arm within a tick.
Every taught pose of the default config is within reach of franky-sim's Panda: none is left out.
"""

from __future__ import annotations

import asyncio
import itertools
import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from feedd.config import Config, load_config
from feedd.drivers.protocol import Driver, DriverError, DriverHalted, FloatArray
from feedd.events import Event, EventBus, EventKind
from feedd.motion import (
    DeliveryGeometry,
    FaceProvider,
    GoalProvider,
    Motion,
    MotionParams,
    MotionResult,
    MotionStep,
    ScoopPointPolicy,
    ScoopReplay,
    SpeedProfile,
    Tolerance,
    Workspace,
    choose_scoop_point,
    fixed_goal,
    load_scoop_demo,
    tracking_goal,
)
from feedd.motion.rotations import angle_between, matrix_to_quat, quat_to_matrix
from feedd.runtime.control_loop import ControlLoop
from feedd.runtime.timers import ClockTimers

pytestmark = pytest.mark.sim

# franky-sim's velocity reading jitters about 0.01 rad/s around the true speed (see feedd_franka.arm).
_VELOCITY_READING_NOISE = 0.02  # rad/s
# franky-sim and the plugin's control thread run on wall time on a shared 2-core machine: the first move
# home (0.29 m) takes 8 s on a quiet one, 22 s beside two busy processes and over 30 s (the config's
# motion timeout) once on CI. This test is about the limits and the poses reached, not the time taken.
_WALL_CLOCK_SLACK = 6.0


@dataclass
class TickLog:
    """What the loop's after-tick hook measured, once per control tick."""

    max_velocity_ratio: float = 0.0  # highest |dq_j| / limit_j seen
    worst: str = ""
    workspace_violations: list[str] = field(default_factory=list)
    ticks: int = 0


class MealRig:
    """feedd's ControlLoop on the Franka driver, with motions built as FlowContext.motion builds them
    (timeouts, stall window and tick period from the config, the config's workspace, home as the
    preferred posture)."""

    def __init__(self, driver: Driver, config: Config) -> None:
        self.driver = driver
        self.config = config
        self.kin = driver.arm.kinematics
        self.home_q = np.array(config.poses.home_joints, dtype=float)
        self.workspace = Workspace(
            lower=config.safety.workspace_min,
            upper=config.safety.workspace_max,
            base_keepout_radius=config.safety.base_keep_away_m,
        )
        self.vmax = np.asarray(self.kin.limits.max_velocity, dtype=float)  # the plugin's own limits
        self.log = TickLog()
        clock = driver.clock
        bus = EventBus(clock.now)
        self.progress: list[Event] = []  # the loop's motion events (every motion_event_every ticks)
        bus.listen(lambda event: self.progress.append(event) if event.kind is EventKind.MOTION else None)
        self.loop = ControlLoop(
            driver,
            config,
            bus,
            ClockTimers(clock.now),
            lockstep=False,
            after_tick=self._after_tick,
        )

    async def _after_tick(self, error: DriverError | None) -> None:
        state = self.driver.arm.joint_state()
        ratio = np.abs(state.velocities) / (self.vmax + _VELOCITY_READING_NOISE)
        j = int(np.argmax(ratio))
        if ratio[j] > self.log.max_velocity_ratio:
            self.log.max_velocity_ratio = float(ratio[j])
            self.log.worst = f"joint {j + 1} at {state.velocities[j]:.3f} rad/s (limit {self.vmax[j]})"
        tool = self.kin.tool_pose(state.positions)[:3, 3]
        violation = self.workspace.violation(tool, "tool")
        if violation is not None:
            self.log.workspace_violations.append(violation)
        self.log.ticks += 1

    def speed_profile(self) -> SpeedProfile:
        s = self.config.meal
        return SpeedProfile(
            far_speed=s.speed_far_mps, near_speed=s.speed_near_mps, far_distance=s.near_face_m
        )

    def motion(
        self, name: str, goal: GoalProvider, *, speed: SpeedProfile | None = None, face: FaceProvider
    ) -> Motion:
        cfg = self.config
        params = MotionParams(
            timeout=cfg.safety.motion_timeout_s * _WALL_CLOCK_SLACK,
            stall_window=cfg.safety.stall_s,
            control_period=1.0 / cfg.control.tick_hz,
        )
        return Motion(
            name,
            self.kin,
            goal,
            workspace=self.workspace,
            speed=speed or self.speed_profile(),
            params=params,
            face=face,
            preferred_posture=self.home_q,
        )

    def home_goal(self) -> GoalProvider:
        home = self.kin.tool_pose(self.home_q)
        return fixed_goal(home[:3, 3], matrix_to_quat(home[:3, :3]))

    def tracking(self) -> float:
        """Median of the measured tool speed over the speed the motion allowed, since the last call: a
        figure for the report (the plugin's velocity stream lags the planner's targets), not a check."""
        events, self.progress = self.progress, []
        ratios = []
        for before, after in itertools.pairwise(event.data for event in events):
            dt = after["elapsed"] - before["elapsed"]
            if dt > 0 and before["speed_limit"] > 0.02:
                moved = np.linalg.norm(np.subtract(after["tool_position"], before["tool_position"]))
                ratios.append(float(moved) / dt / before["speed_limit"])
        return float(np.median(ratios)) if ratios else math.nan

    def assert_at(self, goal: GoalProvider, name: str, tolerance: Tolerance) -> None:
        """The measured pose (not the planner's word) is within the tolerance of the goal's last pose."""
        target = goal(self.driver.clock.now())
        assert target is not None
        pose = self.kin.tool_pose(self.driver.arm.joint_state().positions)
        position_error = float(np.linalg.norm(pose[:3, 3] - target[0]))
        rotation_error = angle_between(pose[:3, :3], quat_to_matrix(target[1]))
        assert position_error <= tolerance.position, f"{name}: {position_error * 1000:.1f} mm from the goal"
        assert rotation_error <= tolerance.rotation, f"{name}: {math.degrees(rotation_error):.2f} deg off"


@pytest.fixture
async def rig(franka: Driver) -> MealRig:
    await franka.arm.enable()
    return MealRig(franka, load_config(environ={}))


@pytest.mark.timeout(1500)  # seven motions at 6 x 30 s each at worst; about 50 s on a quiet machine
async def test_a_meals_motions_reach_their_taught_poses_within_the_limits(rig: MealRig) -> None:
    config = rig.config
    poses = config.poses
    mouth = np.array(poses.delivery_fallback, dtype=float)  # the taught mouth: no camera sees a face

    def face(_now: float) -> FloatArray:
        return mouth  # the spoon slows near the taught mouth as it would near a seen face

    # The feed flow's scoop: the demo replayed at the chosen point of the feeding bowl (fixed policy:
    # its centre), at the meal's replay speed, tracked with the replay's headroom.
    policy = ScoopPointPolicy(
        mode="fixed",
        size_x=poses.scoop_rectangle_m[0],
        size_y=poses.scoop_rectangle_m[1],
        yaw=poses.scoop_rectangle_yaw_rad,
    )
    point = choose_scoop_point(np.array(poses.bowl_scoop_center), policy, np.random.default_rng(0))
    replay = ScoopReplay(load_scoop_demo(), point, config.meal.scoop_speed_factor)
    above = fixed_goal(np.array(poses.above_bowl), np.array(poses.above_bowl_quaternion))
    geometry = DeliveryGeometry(
        stand_off=config.meal.stand_off_m, distance_to_mouth=config.meal.distance_to_mouth_m
    )
    home = rig.home_goal()
    sequence: list[tuple[str, GoalProvider, SpeedProfile | None]] = [
        ("home", home, None),
        ("above_bowl", above, None),
        ("to_scoop", fixed_goal(*replay.start_pose()), None),
        ("scoop", replay.goal(), replay.tracking_speed(rig.speed_profile())),
        ("lift", above, None),
        ("to_standoff", tracking_goal(lambda _now: mouth, config.meal.stand_off_m, geometry), None),
        ("home", home, None),
    ]
    tolerance = Tolerance()
    rig.loop.start()
    try:
        for name, goal, speed in sequence:
            step: MotionStep = await rig.loop.move(rig.motion(name, goal, speed=speed, face=face))
            assert step.result is MotionResult.REACHED, f"{name}: {step.result} {step.detail}"
            rig.assert_at(goal, name, tolerance)
            print(
                f"{name}: {step.elapsed:.2f} s, {step.path_length:.3f} m, "
                f"measured/allowed tool speed {rig.tracking():.2f}"
            )
    finally:
        await rig.loop.stop()
    assert rig.log.ticks > 100
    assert rig.log.max_velocity_ratio <= 1.0, f"too fast: {rig.log.worst}"
    assert not rig.log.workspace_violations, rig.log.workspace_violations[:3]
    print(f"ticks {rig.log.ticks}, fastest {rig.log.worst}")


async def test_a_halt_from_another_thread_stops_a_meal_motion_within_a_tick(rig: MealRig) -> None:
    arm = rig.driver.arm
    poses = rig.config.poses
    above = fixed_goal(np.array(poses.above_bowl), np.array(poses.above_bowl_quaternion))
    rig.loop.start()
    try:
        move = asyncio.ensure_future(rig.loop.move(rig.motion("above_bowl", above, face=lambda _now: None)))
        dt = 1.0 / rig.config.control.tick_hz
        for _ in range(200):  # until it is moving at some speed: braking from faster takes longer
            await rig.driver.clock.advance(dt)
            if np.max(np.abs(arm.joint_state().velocities)) > 0.1:
                break
        assert not move.done() and np.max(np.abs(arm.joint_state().velocities)) > 0.1
        await asyncio.to_thread(arm.halt)
        with pytest.raises(DriverHalted):
            await asyncio.wait_for(move, timeout=2 * dt + 0.1)  # the loop's next tick ends the motion
        await rig.driver.clock.advance(dt)
        stopped = arm.joint_state().positions.copy()
        await asyncio.sleep(0.3)
        drift = float(np.max(np.abs(arm.joint_state().positions - stopped)))
        assert drift < 2e-3, f"kept moving {drift:.4f} rad after halt + one tick"
        assert rig.loop.motion is None
    finally:
        await rig.loop.stop()
