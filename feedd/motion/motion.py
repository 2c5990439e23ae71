"""One motion toward a goal that may move: the gradient planner run tick by tick, with the speed
profile, the workspace, a timeout, a stall detector and the progress fields every motion reports."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from feedd.drivers.protocol import KinematicModel
from feedd.errors import ConfigError, SafetyFault
from feedd.motion.limits import SpeedProfile, Workspace
from feedd.motion.planner import GradientPlanner, PlannerParams, PlanStep, Tolerance
from feedd.motion.rotations import angle_between, quat_normalize, quat_to_matrix, tilt_from_level

FloatArray = NDArray[np.float64]
Goal = tuple[FloatArray, FloatArray]  # tool point (m) and tool quaternion (x, y, z, w), base frame
GoalProvider = Callable[[float], Goal | None]  # clock time -> goal, or None when lost or stale
FaceProvider = Callable[[float], FloatArray | None]  # clock time -> face/mouth point, or None

# Turns a rotation into an equivalent length for progress and stall checks: the arc a point 10 cm
# from the axis travels (about a spoon's length), so 1 rad counts as 0.1 m.
ROTATION_LEVER = 0.1  # m/rad


@runtime_checkable
class ScheduledGoal(Protocol):
    """A goal that moves on a schedule of its own (the scoop replay): the motion is reached only once
    the schedule has finished and the tool is at its last pose, and progress follows the schedule."""

    def __call__(self, now: float) -> Goal | None: ...

    def progress(self, now: float) -> float: ...

    def finished(self, now: float) -> bool: ...


class MotionResult(StrEnum):
    REACHED = "reached"
    TIMEOUT = "timeout"
    STALLED = "stalled"  # no progress for stall_window seconds with the goal still
    GOAL_LOST = "goal_lost"  # the goal provider said None for longer than goal_lost_grace
    REFUSED = "refused"  # the goal is outside the workspace or malformed (detail says why)


@dataclass(frozen=True)
class MotionParams:
    timeout: float = 30.0  # s from the first step
    stall_window: float = 2.0  # s without stall_min_progress of progress while the goal stays put
    stall_min_progress: float = 0.003  # m (rotations through ROTATION_LEVER)
    # A face hidden for a moment (the spoon itself occludes it near the mouth) should not end the
    # motion: hold still this long, then give up.
    goal_lost_grace: float = 1.0  # s
    control_period: float = 1.0 / 60.0  # s: the step size assumed for the first tick
    # A late tick must not turn into a long step: the elapsed time used is capped at this many periods.
    max_tick_periods: float = 3.0

    def __post_init__(self) -> None:
        if min(self.timeout, self.stall_window, self.control_period) <= 0.0:
            raise ConfigError("motion: timeout, stall_window and control_period must be > 0 s")
        if self.goal_lost_grace < 0.0 or self.stall_min_progress < 0.0 or self.max_tick_periods < 1.0:
            raise ConfigError("motion: goal_lost_grace, stall_min_progress >= 0 and max_tick_periods >= 1")


@dataclass(frozen=True, eq=False)
class MotionStep:
    """What one tick of a motion did; the same progress fields for every motion (the dashboard's)."""

    name: str
    q_command: FloatArray  # joint target to send to the driver this tick (rad)
    progress: float  # 0..1 of the initial distance (or of the schedule, for a scheduled goal)
    distance_remaining: float  # m from the tool point to the goal (nan while the goal is lost)
    rotation_remaining: float  # rad from the tool orientation to the goal's (nan while lost)
    path_length: float  # m travelled by the tool point since the first step
    elapsed: float  # s since the first step
    speed_limit: float  # m/s the tool was allowed this tick
    tool_position: FloatArray  # m, at the measured q of this tick
    tilt: float  # rad between the spoon's up normal and vertical, at the measured q
    holding: bool  # standing still because the goal is lost
    done: bool
    result: MotionResult | None = None
    detail: str = ""

    def as_event_data(self) -> dict[str, Any]:
        """The progress fields for an EventKind.MOTION event (JSON-ready)."""

        def finite(value: float) -> float | None:
            return value if math.isfinite(value) else None

        return {
            "motion": self.name,
            "progress": round(self.progress, 4),
            "distance_remaining": finite(self.distance_remaining),
            "rotation_remaining": finite(self.rotation_remaining),
            "path_length": self.path_length,
            "elapsed": self.elapsed,
            "speed_limit": self.speed_limit,
            "tool_position": self.tool_position.tolist(),
            "tilt": self.tilt,
            "holding": self.holding,
            "done": self.done,
            "result": None if self.result is None else self.result.value,
            "detail": self.detail,
        }


def fixed_goal(position: ArrayLike, quaternion: ArrayLike) -> GoalProvider:
    """A goal that does not move."""
    goal = (np.asarray(position, dtype=np.float64).copy(), quat_normalize(quaternion))
    return lambda _now: goal


@dataclass(frozen=True, eq=False)
class _StallMark:
    """The last time the motion made progress, or the goal moved (a moving goal is not a stall)."""

    stamp: float
    remaining: float
    goal_position: FloatArray
    goal_rotation: FloatArray


@dataclass(frozen=True, eq=False)
class _Tick:
    """What every report of one tick shares."""

    position: FloatArray
    tilt: float
    elapsed: float
    hold: FloatArray  # the joint target that stands still: the last command (or q on the first tick)


class Motion:
    """Step it once per control tick with the measured joints and the clock time.

    Not thread-safe and not async: the meal controller's motion task owns it. Once done, ``step``
    returns the final step again (its q_command holds the arm where the motion ended).
    """

    def __init__(
        self,
        name: str,
        model: KinematicModel,
        goal: GoalProvider,
        *,
        workspace: Workspace | None = None,
        speed: SpeedProfile | None = None,
        planner: PlannerParams | None = None,
        tolerance: Tolerance | None = None,
        params: MotionParams | None = None,
        face: FaceProvider | None = None,
        preferred_posture: ArrayLike | None = None,
    ) -> None:
        self.name = name
        self.model = model
        self.goal = goal
        self.workspace = workspace or Workspace()
        self.speed = speed or SpeedProfile()
        self.tolerance = tolerance or Tolerance()
        self.params = params or MotionParams()
        self.face = face
        self.planner = GradientPlanner(
            model, planner, preferred_posture=preferred_posture, workspace=self.workspace
        )
        self._schedule = goal if isinstance(goal, ScheduledGoal) else None
        self._start: float | None = None
        self._last_stamp = 0.0
        self._last_position: FloatArray | None = None
        self._last_command: FloatArray | None = None
        self._last_progress = 0.0
        self._path_length = 0.0
        self._speed = 0.0  # m/s allowed last tick, for the acceleration ramp
        self._angular_speed = 0.0  # rad/s allowed last tick
        self._initial_remaining: float | None = None
        self._lost_since: float | None = None
        self._stall: _StallMark | None = None
        self._final: MotionStep | None = None

    @property
    def result(self) -> MotionResult | None:
        return None if self._final is None else self._final.result

    @property
    def done(self) -> bool:
        return self._final is not None

    @property
    def path_length(self) -> float:
        """Metres travelled by the tool point so far (the paper's efficiency metric divides grams by it)."""
        return self._path_length

    def step(self, q: ArrayLike, now: float) -> MotionStep:
        if self._final is not None:
            return self._final
        q = np.asarray(q, dtype=np.float64)
        tick, dt, rotation = self._begin(q, now)

        try:
            goal = self.goal(now)
        except SafetyFault as fault:  # a provider may refuse a goal it cannot make safe
            return self._report(
                tick, tick.hold, self._last_progress, result=MotionResult.REFUSED, detail=fault.message
            )
        if goal is None:
            return self._hold_for_lost_goal(tick, now)
        self._lost_since = None
        goal_position = np.asarray(goal[0], dtype=np.float64)
        try:
            goal_rotation = quat_to_matrix(goal[1])
        except ValueError as bad:
            return self._report(
                tick, tick.hold, self._last_progress, result=MotionResult.REFUSED, detail=str(bad)
            )
        violation = self.workspace.violation(goal_position)
        if violation is not None:
            return self._report(
                tick, tick.hold, self._last_progress, result=MotionResult.REFUSED, detail=violation
            )

        speed_limit = self._speed_limit(tick.position, goal_position, now, dt)
        angular_limit = self._angular_limit(angle_between(rotation, goal_rotation), dt)
        plan = self.planner.step(
            q,
            goal_position,
            goal[1],
            translation_step=speed_limit * dt,
            rotation_step=angular_limit * dt,
            dt=dt,
            tolerance=self.tolerance,
        )
        remaining = plan.position_error + ROTATION_LEVER * plan.rotation_error
        if self._initial_remaining is None:
            self._initial_remaining = remaining
        errors = (plan.position_error, plan.rotation_error)

        if plan.reached and (self._schedule is None or self._schedule.finished(now)):
            return self._report(tick, plan.q_next, 1.0, *errors, speed_limit, result=MotionResult.REACHED)
        progress = self._progress(remaining, now)
        if tick.elapsed > self.params.timeout:
            detail = f"not reached in {self.params.timeout:.1f} s"
            return self._report(
                tick, tick.hold, progress, *errors, result=MotionResult.TIMEOUT, detail=detail
            )
        stalled = self._stalled(now, remaining, goal_position, goal_rotation, plan)
        if stalled:
            return self._report(
                tick, tick.hold, progress, *errors, result=MotionResult.STALLED, detail=stalled
            )
        return self._report(tick, plan.q_next, progress, *errors, speed_limit)

    def _begin(self, q: FloatArray, now: float) -> tuple[_Tick, float, FloatArray]:
        if self._start is None:
            self._start = now
            dt = self.params.control_period
        else:
            dt = min(
                max(now - self._last_stamp, 0.0), self.params.control_period * self.params.max_tick_periods
            )
        self._last_stamp = now
        pose = self.model.tool_pose(q)
        position = pose[:3, 3].copy()
        rotation = pose[:3, :3].copy()
        # Path of the measured tool point, so it counts what the spoon really travelled.
        if self._last_position is not None:
            self._path_length += float(np.linalg.norm(position - self._last_position))
        self._last_position = position
        tick = _Tick(
            position=position,
            tilt=tilt_from_level(rotation),
            elapsed=now - self._start,
            hold=q.copy() if self._last_command is None else self._last_command,
        )
        return tick, dt, rotation

    def _hold_for_lost_goal(self, tick: _Tick, now: float) -> MotionStep:
        self._speed = self._angular_speed = 0.0
        self._stall = None  # not the arm's fault: the stall clock starts again when the goal is back
        if self._lost_since is None:
            self._lost_since = now
        lost_for = now - self._lost_since
        result: MotionResult | None = None
        detail = "goal lost: holding position"
        if lost_for > self.params.goal_lost_grace:
            result, detail = MotionResult.GOAL_LOST, f"goal lost for {lost_for:.2f} s"
        elif tick.elapsed > self.params.timeout:
            result, detail = MotionResult.TIMEOUT, f"not reached in {self.params.timeout:.1f} s"
        return self._report(tick, tick.hold, self._last_progress, holding=True, result=result, detail=detail)

    def _report(
        self,
        tick: _Tick,
        q_command: FloatArray,
        progress: float,
        distance_remaining: float = math.nan,
        rotation_remaining: float = math.nan,
        speed_limit: float = 0.0,
        *,
        holding: bool = False,
        result: MotionResult | None = None,
        detail: str = "",
    ) -> MotionStep:
        self._last_command = q_command
        self._last_progress = min(1.0, max(0.0, progress))
        step = MotionStep(
            name=self.name,
            q_command=q_command,
            progress=self._last_progress,
            distance_remaining=distance_remaining,
            rotation_remaining=rotation_remaining,
            path_length=self._path_length,
            elapsed=tick.elapsed,
            speed_limit=speed_limit,
            tool_position=tick.position,
            tilt=tick.tilt,
            holding=holding,
            done=result is not None,
            result=result,
            detail=detail,
        )
        if result is not None:
            self._final = step
        return step

    def _speed_limit(self, position: FloatArray, goal_position: FloatArray, now: float, dt: float) -> float:
        """Tool speed this tick: the face profile, ramped up from rest and braking into the goal."""
        if self.face is None:
            allowed = self.speed.speed_at(None)
        else:
            face = self.face(now)
            # The face provider has lost the face: it may be close, so go at the near-face speed.
            distance = None if face is None else float(np.linalg.norm(position - face))
            allowed = self.speed.near_speed if distance is None else self.speed.speed_at(distance)
        braking = self.speed.braking_speed(float(np.linalg.norm(goal_position - position)))
        self._speed = min(allowed, braking, self._speed + self.speed.max_acceleration * dt)
        return self._speed

    def _angular_limit(self, angle_to_goal: float, dt: float) -> float:
        accel = self.speed.max_angular_acceleration
        braking = math.sqrt(2.0 * accel * angle_to_goal)
        self._angular_speed = min(self.speed.angular_speed, braking, self._angular_speed + accel * dt)
        return self._angular_speed

    def _progress(self, remaining: float, now: float) -> float:
        if self._schedule is not None:
            # Following a schedule: done only when the schedule is and the tool is at its end.
            return min(self._schedule.progress(now), 0.99)
        initial = self._initial_remaining or 0.0
        if initial <= 1e-9:
            return 1.0
        return 1.0 - remaining / initial

    def _stalled(
        self,
        now: float,
        remaining: float,
        goal_position: FloatArray,
        goal_rotation: FloatArray,
        plan: PlanStep,
    ) -> str:
        """Why the motion is stuck, or "" while it is not."""
        mark = self._stall
        min_progress = self.params.stall_min_progress
        if mark is not None:
            goal_moved = float(np.linalg.norm(goal_position - mark.goal_position))
            goal_moved += ROTATION_LEVER * angle_between(mark.goal_rotation, goal_rotation)
            if remaining >= mark.remaining - min_progress and goal_moved <= min_progress:
                if now - mark.stamp <= self.params.stall_window:
                    return ""
                at_limit = (
                    f"; joints at their limits: {list(plan.joints_at_limit)}" if plan.joints_at_limit else ""
                )
                return (
                    f"no progress for {now - mark.stamp:.1f} s, {plan.position_error:.3f} m and "
                    f"{math.degrees(plan.rotation_error):.1f} deg from the goal{at_limit}"
                )
        self._stall = _StallMark(now, remaining, goal_position.copy(), goal_rotation.copy())
        return ""
