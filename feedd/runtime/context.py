"""What a flow is, and the one small context through which it talks to the runtime.

A flow (feedd/flows/) declares its states, the commands it adds, its transitions and a step per state
that does something; the runtime builds the machine from the declarations, starts a state's step when
the state is entered and cancels it when the state is left. A step moves the arm, waits, looks and
publishes results only through its ``FlowContext``: never through the control loop's internals or
another flow.
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine, Mapping
from dataclasses import dataclass, fields
from enum import StrEnum
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import numpy as np

from feedd.commands import Command, CommandKind
from feedd.config import Config, MealSettings
from feedd.drivers.protocol import (
    DriverInfo,
    FloatArray,
    Frame,
    GripperState,
    GroundTruth,
    KinematicModel,
    ToolFrame,
    ToolName,
)
from feedd.errors import SafetyFault
from feedd.events import EventKind
from feedd.motion.limits import SpeedProfile, Workspace
from feedd.motion.motion import GoalProvider, Motion, MotionParams, MotionResult, MotionStep, fixed_goal
from feedd.motion.planner import Tolerance
from feedd.motion.rotations import matrix_to_quat
from feedd.motion.tools import with_tool
from feedd.runtime.machine import StateSpec, Transition
from feedd.runtime.timers import ClockTimers
from feedd.scene.table import SceneObject
from feedd.vision.mouth import MouthEstimate

if TYPE_CHECKING:
    from feedd.runtime.runtime import Runtime

T = TypeVar("T")
# How the router answers a command: (accepted, reason, code).
Outcome = tuple[bool, str, str]
Step = Callable[[], Coroutine[Any, Any, None]]


class Flow:
    """A job the robot does on the shared runtime. Subclasses declare the class attributes."""

    name: ClassVar[str]
    states: ClassVar[tuple[StateSpec, ...]]
    # Commands that fire a trigger of the same name, beyond the runtime's own (go, cancel, pause, ...).
    commands: ClassVar[frozenset[CommandKind]] = frozenset()
    # Where cancel goes from awaiting_go or paused while this flow runs.
    hold_cancel_to: ClassVar[StrEnum]
    # Why a command is refused in a state, when the runtime's generic words would not say enough.
    refusals: ClassVar[Mapping[tuple[CommandKind, str], str]] = {}
    # The keyword options the flow takes when it is built (the runtime passes on only these).
    options: ClassVar[frozenset[str]] = frozenset()

    def __init__(self, ctx: FlowContext) -> None:
        self.ctx = ctx

    def transitions(self) -> list[Transition]:
        """The flow's own transitions (people's commands and the step-finished triggers)."""
        return []

    def step(self, state: StrEnum) -> Step | None:
        """The work of ``state``: started when the state is entered, cancelled when it is left."""
        return None

    def prepare(self, command: Command) -> CommandKind | Outcome | None:
        """Before routing: a trigger to fire instead of ``command.kind``, a finished answer, or None
        when the command is not this flow's business."""
        return None

    def entered(self, before: StrEnum, after: StrEnum, trigger: str) -> None:
        """The machine moved (before any step starts)."""

    def check_settings(self, settings: MealSettings) -> None:
        """Refuse settings this flow cannot honour (raise a FeeddError saying why); before they apply."""

    def auto_continues(self, state: StrEnum, trigger: str) -> bool:
        """In auto autonomy, whether entering ``state`` by ``trigger`` starts the next round by itself."""
        return False

    def waiting_for(self, state: StrEnum) -> str | None:
        """What the person may do now, when the flow knows better than the state's declaration."""
        return None

    def status_fields(self) -> dict[str, Any]:
        """The flow's part of the status (placed after the runtime's own fields)."""
        return {}

    def run_id(self) -> str | None:
        """The id of the run in progress (a meal), put on state and fault events."""
        return None

    def shutdown(self) -> None:
        """The daemon stops: close the run's record."""


class FlowContext:
    """The runtime as a flow sees it."""

    def __init__(self, runtime: Runtime) -> None:
        self._rt = runtime

    # ------------------------------------------------------------------ settings, time, state

    @property
    def config(self) -> Config:
        return self._rt.config

    @property
    def settings(self) -> MealSettings:
        return self._rt.settings

    def update_settings(self, changes: dict[str, Any]) -> MealSettings:
        return self._rt.update_settings(changes)

    @property
    def timers(self) -> ClockTimers:
        return self._rt.timers

    def now(self) -> float:
        return self._rt.clock.now()

    @property
    def state(self) -> StrEnum:
        return self._rt.state

    @property
    def busy(self) -> bool:
        return self._rt.busy

    @property
    def auto_continue_pending(self) -> bool:
        return self._rt.supervisor.auto_pending

    @property
    def driver_info(self) -> DriverInfo:
        return self._rt.driver.info

    @property
    def ground_truth(self) -> GroundTruth | None:
        return self._rt.driver.truth

    # ------------------------------------------------------------------ the machine

    async def fire(self, trigger: str) -> bool:
        """Fire one of the flow's triggers (a step finished)."""
        return await self._rt.supervisor.fire(trigger)

    async def next(self, trigger: str, step: StrEnum) -> None:
        """Go on to ``step`` by ``trigger``, or wait for a go first when every motion is go-gated."""
        await self._rt.supervisor.next(trigger, step)

    def clear_pending(self) -> None:
        """Forget the step a go would start (the run it belonged to is over)."""
        self._rt.supervisor.pending = None

    def publish(self, kind: EventKind, **data: Any) -> None:
        self._rt.bus.publish(kind, **data)

    def publish_result(self, result: FlowResult) -> None:
        """A typed result on the bus (the store and the dashboard read its fields)."""
        self._rt.bus.publish(result.event_kind, **result.as_event())

    def publish_state(self, state: StrEnum, trigger: str) -> None:
        self._rt.publish_state(state, trigger)

    def reset_contact_peak(self) -> None:
        """A bite or sip begins: its peak contact force on the person counts from here."""
        self._rt.contact.reset_peak()

    def contact_peak_n(self) -> float | None:
        """The largest contact force on the person since ``reset_contact_peak`` (None: not measured)."""
        peak = self._rt.contact.peak_n
        return None if peak is None else round(peak, 3)

    def report_fault(self, code: str, message: str) -> None:
        """A fault event (the machine is not stopped by it): what went wrong, in the current state."""
        self._rt.report_fault(code, message)

    # ------------------------------------------------------------------ the arm

    @property
    def kin(self) -> KinematicModel:
        return self._rt.kin

    @property
    def home_q(self) -> FloatArray:
        return self._rt.home_q

    def joint_positions(self) -> FloatArray:
        return self._rt.driver.arm.joint_state().positions.copy()

    def tool_position(self) -> FloatArray:
        return self.kin.tool_pose(self._rt.driver.arm.joint_state().positions)[:3, 3]

    @property
    def displaced(self) -> bool:
        """The arm may be away from home (a restart or a reset stopped it wherever it was)."""
        return self._rt.displaced

    def arm_home(self) -> None:
        """The arm is home again on a checked path."""
        self._rt.displaced = False
        self._rt.displaced_notice = None

    @property
    def displaced_notice(self) -> str | None:
        return self._rt.displaced_notice

    def speed_profile(self) -> SpeedProfile:
        s = self.settings
        return SpeedProfile(
            far_speed=s.speed_far_mps, near_speed=s.speed_near_mps, far_distance=s.near_face_m
        )

    def motion(
        self,
        name: str,
        goal: GoalProvider,
        *,
        speed: SpeedProfile | None = None,
        lost_grace: float = 1.0,
        posture: FloatArray | None = None,
        tool: ToolName | None = None,
        frame: ToolFrame | None = None,
        tolerance: Tolerance | None = None,
    ) -> Motion:
        """A motion of the tool point (the spoon frame), or of ``tool``'s point, or of ``frame``'s (a
        tool frame the flow composed, such as a turned grasp's): the goal is that point's pose, and the
        workspace box holds that point. ``tolerance``: how close counts as there (the planner's
        default, 5 mm and 2 degrees, unless a move needs finer)."""
        cfg = self.config
        kin = self.kin
        if frame is not None:
            kin = with_tool(self.kin, frame)
        elif tool is not None and tool is not ToolName.SPOON:
            frame = self.driver_info.tools.get(tool)
            if frame is None:
                raise SafetyFault(f"{name}: the driver has no {tool.value} tool point")
            kin = with_tool(self.kin, frame)
        params = MotionParams(
            timeout=cfg.safety.motion_timeout_s,
            stall_window=cfg.safety.stall_s,
            goal_lost_grace=lost_grace,
            control_period=1.0 / cfg.control.tick_hz,
        )
        return Motion(
            name,
            kin,
            goal,
            workspace=self._rt.workspace,
            speed=speed or self.speed_profile(),
            params=params,
            face=self._rt.perception.face_point,
            preferred_posture=self.home_q if posture is None else posture,
            tolerance=tolerance,
        )

    async def move(self, motion: Motion) -> MotionStep:
        """Run one motion to its end (one at a time: a second one while one runs is a fault)."""
        return await self._rt.loop.move(motion)

    async def go_checked(self, name: str, goal: GoalProvider, **kwargs: Any) -> MotionStep:
        """A motion that must reach its goal (else a SafetyFault); kwargs go to ``motion``."""
        step = await self.move(self.motion(name, goal, **kwargs))
        if step.result is not MotionResult.REACHED:
            result = step.result.value if step.result else "no result"
            raise SafetyFault(f"{name}: {result} {step.detail}".strip())
        return step

    def home_goal(self) -> GoalProvider:
        home = self.kin.tool_pose(self.home_q)
        return fixed_goal(home[:3, 3], matrix_to_quat(home[:3, :3]))

    # ------------------------------------------------------------------ the gripper

    async def grasp(self, width: float = 0.0, force: float = 20.0) -> GripperState:
        """Close the fingers; the driver says what they caught (HOLDING, EMPTY or FAILED)."""
        return await self._rt.driver.arm.grasp(width, force)

    async def release(self, width: float = 0.08) -> GripperState:
        """Open the fingers: what they held is let go."""
        return await self._rt.driver.arm.release(width)

    def gripper(self) -> GripperState:
        return self._rt.driver.arm.gripper()

    # ------------------------------------------------------------------ perception

    def set_camera(self, name: str, hz: float) -> None:
        self._rt.perception.set_camera(name, hz)

    async def fresh_frame(self, name: str, after: float) -> Frame:
        return await self._rt.perception.fresh_frame(name, after)

    async def off_loop(self, fn: Callable[..., T], *args: Any) -> T:
        """Blocking work (vision) in a thread; in lockstep the clock waits for it."""
        return await self._rt.loop.off_loop(fn, *args)

    def mouth_estimate(self) -> tuple[MouthEstimate | None, float]:
        return self._rt.perception.mouth_estimate()

    def face_point(self, now: float) -> FloatArray | None:
        return self._rt.perception.face_point(now)

    async def look_at_table(self, after: float, *, hz: float, timeout_s: float) -> tuple[SceneObject, ...]:
        """The object table as of a workspace frame taken after ``after`` (the camera is on meanwhile)."""
        return await self._rt.perception.look_at_table(after, hz=hz, timeout_s=timeout_s)

    @property
    def workspace(self) -> Workspace:
        """The box the tool point must stay in (a motion refuses a goal outside it)."""
        return self._rt.workspace

    def fallback_mouth(self) -> FloatArray:
        """The taught delivery point, standing in for the mouth when no face has been seen."""
        return np.array(self.config.poses.delivery_fallback)


@dataclass(frozen=True)
class FlowResult:
    """A typed result a flow publishes (a scoop, a bite, a sip): one event of ``event_kind`` whose
    fields are the dataclass's, with the simulator's ground truth (evaluation only) merged in."""

    event_kind: ClassVar[EventKind]

    def as_event(self) -> dict[str, Any]:
        data = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "truth"}
        data.update(getattr(self, "truth", {}))
        return data
