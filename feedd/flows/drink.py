"""The drink flow (the drinking paper): find and grasp the cup, carry it upright to 20 cm in front of
the mouth, bring the rim to the lips, tilt in steps, tilt back, move away, put it back and let go.

The seven sub-tasks are states; in step autonomy each motion waits for the person's go (``gated``). At
the lips the paper's proposed finite state machine runs: each go tilts the cup one more step
(``meal.drink_tilt_step_deg``, the last one cut short at the maximum) on the circular orbit about the
rim, never past ``drink_tilt_max_deg`` (a go at the maximum is refused with that reason and nothing
moves); ``less`` tilts it back upright,
which ends the sip (the person's explicit signal for sub-task 5; a go never tilts back, so an extra go
can never surprise anyone by moving the cup). Cancel from any drink state goes to ``returning``: the
cup is brought upright, away from the face, put back where it was taken and let go; that always
finishes (cancel is refused there) and never opens the fingers in mid-air. An e-stop leaves the cup
held and the arm still (the runtime halts it); after the reset, drink or cancel puts the cup back.

In bite and auto autonomy the drink command alone runs the flow up to the lips; every tilt still waits
for the person. Before sub-task 1 the spoon is put in its holder when it is in the hand (a gated tool
change of its own).

The grasp is checked by the gripper's width: a cup held off its axis reads narrower than its diameter,
and its rim is not where the hand's cup frame says. Such a cup is let go where it stands (a
``let_go_askew`` tool event), looked at again and taken once more; askew twice, or not seen again
near where it was, the drink stops with fault ``cup_grasp_askew``. After a reset that stopped the
empty hand at the cup, cancel (or a new drink, before its grasp) backs it out along the approach
before it goes home.

Perception: the cup from the workspace camera's colour classifier (feedd/vision/cup.py); a drink with
no cup in view is refused (a refused COMMAND event with code ``no_cup``; nothing moved). The mouth from
the forehead/cheek plane shifted by the person's offset u (feedd/vision/occluded_mouth.py), u
calibrated from one frame while the cup is still far from the face; every motion toward the face holds
without a fresh estimate and gives up (returning) after ``safety.face_lost_retreat_s``. A sip's first
tilt needs a fresh estimate too (the same hold, then the cup goes back); its later steps, which turn
the cup about the rim and hide the whole face behind the hand, need the mouth seen within
``TILT_MOUTH_MAX_AGE_S``.

The rim point that goes to the lips is ``drink.rim_azimuth_deg`` round the cup from the one opposite
the palm (``rim_frame``; the grasp itself is the driver's: ``held_frame``): the hand is turned to the
side at the face, which keeps the Panda's tilt on its wrist.

Results: a ``Sip`` per sip (with the simulator's millilitres drunk and spilled, evaluation only).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import uuid
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any, ClassVar, Protocol

import numpy as np

from feedd.commands import Command, CommandKind, CommandResult
from feedd.drivers.protocol import FloatArray, GripResult, KinematicModel, ToolFrame, ToolName
from feedd.errors import BadInput, SafetyFault
from feedd.events import EventKind
from feedd.flows import tools
from feedd.motion.drink import (
    TiltGoal,
    WaypointGoal,
    carry_waypoints,
    horizontal_normal,
    lips_pose,
    standoff_pose,
    tilt_of,
    upright_toward,
)
from feedd.motion.motion import GoalProvider, MotionResult, fixed_goal
from feedd.motion.planner import Tolerance
from feedd.motion.rotations import matrix_to_quat, pose_from_rotation, quat_to_matrix
from feedd.motion.tools import round_the_cup, turned_half, with_tool
from feedd.runtime.context import Flow, FlowContext, FlowResult, Outcome, Step
from feedd.runtime.machine import Core, StateSpec, Transition, transition
from feedd.vision.cup import CupSighting, find_cup
from feedd.vision.occluded_mouth import OccludedMouth, PlaneMouth

log = logging.getLogger(__name__)

PRE_GRASP_M = 0.08  # the open fingers come in along the grasp heading from this far back
ABOVE_PRE_M = 0.15  # and down to there from this far above (not swung in low over the bowls)
LIFT_M = 0.12  # the cup is lifted this far straight up before it is carried
# Fingers round a cup in its grasp close to its diameter within drink.grasp_width_tolerance_m. Narrower,
# they hold it off its axis and tipped: in the sim a rim seen 13-14 mm off gave 62-66 mm on the 76 mm
# cup, held 11-16 degrees over, and its drink missed the mouth; square grasps read 75-77 mm.
GRASP_ATTEMPTS = 2  # an askew grasp is let go, the cup looked at again and taken once more
# Let go, an askew cup rights itself where it stood; seen farther than this from the first look, it fell
# or the second look saw something else: not taken again.
REGRASP_MAX_MOVE_M = 0.03
# The open fingers (80 mm) pass the 76 mm cup with 2 mm a side. So the hand ends its move down to the
# approach line within 1.5 mm and 0.5 degrees (the planner's default, 5 mm, left it 5.5 mm to the side),
# and goes in on the line at the speed it has at the mouth, its waypoints 5 mm apart. Measured in the
# sim (seed 408, the 45-degree rim point's arm posture): at the carry's 15 cm/s with waypoints 2 cm
# apart the hand swung 12 mm off the line going in and pushed the cup over; slowed alone, 6.6 mm; with
# the close waypoints too, under 2.6 mm, and the cup moved 2 mm. The same for backing out of it.
ON_THE_LINE = Tolerance(position=0.0015, rotation=math.radians(0.5))
AT_CUP_SPACING_M = 0.005
AT_CUP_SPEED_MPS = 0.06  # at most (the measured speed; slower when the person's near-face speed is)
PUT_DOWN_CLEARANCE_M = 0.003  # let go this far over where it stood (the planner stops within 5 mm)
# Between the table and the face the cup passes here (``held_frame``'s point; the grasp's heading
# kept): straight from the grasp posture to the face the Panda's joints 2 and 5 run into their limits
# (measured in the sim).
TRANSIT = np.array([0.45, -0.05, 0.30])
# Before the grasp the hand goes to the stand-off of the taught delivery point, the cup's heading along
# this face normal (the person's nominal one): from home that puts the wrist in the posture that reaches
# both the cup and the face (the other one, from home straight to the cup, cannot get to the face).
READY_FACE_NORMAL = np.array([-0.899, -0.438, 0.0])
READY_DISTANCE_M = 0.30  # from the taught delivery point: farther than the stand-off (no mouth seen yet)
# The hand holds the cup from the side, its 20 cm of fingers' travel across the heading, the forearm
# 5 mm over the table: coming in along the line from the base, in the sim's layout the hand's end
# reaches the bowl of peas; turned 30 degrees clockwise every link clears the bowls by 4 mm or more
# (checked with PyBullet's closest points along the planned path).
GRASP_HEADING_OFFSET_DEG = -30.0
# The tilt: with the rim point opposite the palm at the lips (drink.rim_azimuth_deg = 0) the tilt turns
# joint 7 into its limit at 45-50 degrees and the shoulder swings to hold the rim (none of 58 postures
# tilts 70 degrees clear, bench/bench_tilt_reach.py). The default drinks from the rim point 45 degrees
# round the cup instead, the hand turned to the side at the face, and the tilt runs on the wrist.
# Turned half a turn (drink.hand_turned, an alternative kept off), the hand takes the cup coming in 90
# degrees further round, near the heading it has at the face: the carry to the face then turns joint 7
# little, and the tilt at the lips keeps it inside its range (turned: 17 of 68). From 60 degrees or
# less joint 7 left its range on the way to the transit (the path rehearsed on the model from the spoon
# holder). In the sim's table layout this hand sweeps the bottle (knocked 12 cm on seed 33).
TURNED_GRASP_HEADING_OFFSET_DEG = 90.0
SETTLE_AFTER_SIP_S = 1.0  # what is still running over the rim when the cup is upright again
TILT_EPS_DEG = 0.5
# s: a later tilt step of a sip needs the mouth seen this recently (the first needs a fresh one; see
# _tilt). Tilted past 30-40 degrees the hand hides the whole face from the scene camera (sim, seed 4:
# one estimate in the 73 frames from the fourth 10-degree step to the end of the sip), and a sip of
# such steps, each asked for by a go, takes 20-30 s before the drink comes (it pours from ~65 degrees).
TILT_MOUTH_MAX_AGE_S = 45.0


class DrinkState(StrEnum):
    LOOKING = "looking_for_cup"
    CHANGING_TOOL = "putting_spoon_away"
    GRASPING = "grasping_cup"
    CARRYING = "carrying_cup"
    TO_LIPS = "cup_to_lips"
    AT_LIPS = "cup_at_lips"
    TILTING = "tilting_cup"
    TILTING_BACK = "tilting_cup_back"
    MOVING_AWAY = "cup_away_from_face"
    RETURNING = "returning_cup"


S = DrinkState
_BACK = S.RETURNING

STATES: tuple[StateSpec, ...] = (
    StateSpec(S.LOOKING, "looking for the cup", busy=True, cancel_to=Core.IDLE),
    StateSpec(S.CHANGING_TOOL, "putting the spoon in its holder", moving=True, gated=True, cancel_to=_BACK),
    StateSpec(S.GRASPING, "finding and grasping the cup", moving=True, gated=True, cancel_to=_BACK),
    StateSpec(
        S.CARRYING,
        "carrying the cup upright to the front of the face",
        moving=True,
        gated=True,
        cancel_to=_BACK,
    ),
    StateSpec(S.TO_LIPS, "bringing the cup's rim to the lips", moving=True, gated=True, cancel_to=_BACK),
    StateSpec(
        S.AT_LIPS,
        "holding the cup at the lips",
        busy=True,
        cancel_to=_BACK,
        waits_for="go to tilt the cup one step, less to tilt it back, cancel to stop",
    ),
    StateSpec(S.TILTING, "tilting the cup", moving=True, cancel_to=_BACK),
    StateSpec(S.TILTING_BACK, "tilting the cup back upright", moving=True, cancel_to=_BACK),
    StateSpec(S.MOVING_AWAY, "moving the cup away from the face", moving=True, gated=True, cancel_to=_BACK),
    # the return always finishes: cancel is refused there
    StateSpec(S.RETURNING, "putting the cup back on the table", moving=True, gated=True),
)

SUB_TASKS: dict[StrEnum, str] = {
    S.LOOKING: "0 look for the cup",
    S.CHANGING_TOOL: "0 put the spoon away",
    S.GRASPING: "1 find and grasp the cup",
    S.CARRYING: "2 carry it upright in front of the face",
    S.TO_LIPS: "3 rim to the lips",
    S.AT_LIPS: "4 tilt",
    S.TILTING: "4 tilt",
    S.TILTING_BACK: "5 tilt back",
    S.MOVING_AWAY: "6 move away",
    S.RETURNING: "7 put it back and let go",
}

REFUSALS: dict[tuple[CommandKind, str], str] = {
    (CommandKind.CANCEL, S.RETURNING): "already putting the cup back; that always finishes",
    (CommandKind.LESS, S.TILTING): "the cup is tilting: wait until it stops, then say less",
}


# ---------------------------------------------------------------------- typed results


@dataclass(frozen=True)
class Sip(FlowResult):
    """One sip: tilted from upright up to ``tilt_deg`` and back (or cancelled on the way)."""

    event_kind: ClassVar[EventKind] = EventKind.SIP
    drink_id: str
    sip_index: int
    tilt_deg: float
    tilts: int  # the go's it took
    duration_s: float
    result: str  # "sipped" | "cancelled"
    source: str  # the command that started the sip
    command_id: int
    mouth_estimate: list[float] | None
    truth: dict[str, Any] = field(default_factory=dict)
    # The largest contact force on the person since the previous sip (or the drink's start), N; None
    # where the driver cannot measure it.
    max_contact_n: float | None = None


# ---------------------------------------------------------------------- perception (replaceable)


class DrinkSensing(Protocol):
    """What the flow sees: the cup on the table, and the mouth while the cup may hide it."""

    async def find_cup(self, ctx: FlowContext) -> CupSighting | None: ...

    async def calibrate_mouth(self, ctx: FlowContext) -> None:
        """The per-user offset from one unoccluded frame (BadInput saying why it failed)."""

    async def track_mouth(self, ctx: FlowContext) -> None:
        """Keep the mouth estimate fresh until cancelled."""

    def mouth(self, now: float, max_age: float) -> PlaneMouth | None: ...


class CameraSensing:
    """The robot's cameras: the workspace camera for the cup, the scene camera for the mouth."""

    def __init__(self) -> None:
        self.occluded = OccludedMouth()

    async def find_cup(self, ctx: FlowContext) -> CupSighting | None:
        start = ctx.now()
        ctx.set_camera("workspace", 2.0)
        try:
            frame = await ctx.fresh_frame("workspace", start)
            return await ctx.off_loop(find_cup, frame)
        finally:
            ctx.set_camera("workspace", 0.0)

    async def calibrate_mouth(self, ctx: FlowContext) -> None:
        ctx.set_camera("scene", ctx.config.vision.scene_rate_hz)
        frame = await ctx.fresh_frame("scene", ctx.now())
        await ctx.off_loop(self.occluded.calibrate, frame)

    async def track_mouth(self, ctx: FlowContext) -> None:
        ctx.set_camera("scene", ctx.config.vision.scene_rate_hz)
        after = ctx.now()
        while True:
            frame = await ctx.fresh_frame("scene", after)
            after = frame.stamp
            with contextlib.suppress(BadInput):
                await ctx.off_loop(self.occluded.estimate, frame)

    def mouth(self, now: float, max_age: float) -> PlaneMouth | None:
        return self.occluded.latest(now, max_age)


# ---------------------------------------------------------------------- ground truth (evaluation)


def _cup_truth(ctx: FlowContext) -> Any | None:
    """The sim's CupTruth (evaluation only: it goes on results, never into a decision)."""
    truth = ctx.ground_truth
    snapshot = getattr(truth, "snapshot", None)
    return getattr(snapshot(), "cup", None) if callable(snapshot) else None


# ---------------------------------------------------------------------- the flow


@dataclass
class SipRun:
    index: int
    started: float
    source: str
    command_id: int
    tilts: int = 0
    max_tilt: float = 0.0
    truth_start: tuple[float, float] | None = None


@dataclass
class DrinkRun:
    drink_id: str
    started: float
    source: str
    command_id: int
    cup: CupSighting | None = None
    approach: FloatArray | None = None  # horizontal unit: the line from the base to the cup
    sips: list[dict[str, Any]] = field(default_factory=list)
    sip: SipRun | None = None
    result: str = ""  # "" while it runs; then cancelled | face_lost | missed | grasp_askew (done if none)
    standoff_rim: FloatArray | None = None  # where the rim waited at the stand-off, before the lips
    reached_lips: bool = False


def _rounded(v: FloatArray) -> list[float]:
    return [round(float(x), 4) for x in v]


class DrinkFlow(Flow):
    name = "drink"
    states = STATES
    commands = frozenset({CommandKind.DRINK, CommandKind.LESS})
    hold_cancel_to = S.RETURNING
    refusals = REFUSALS
    options = frozenset({"drink_sensing"})

    def __init__(self, ctx: FlowContext, *, drink_sensing: DrinkSensing | None = None) -> None:
        super().__init__(ctx)
        self.sensing: DrinkSensing = drink_sensing or CameraSensing()
        self.run: DrinkRun | None = None
        self.tilt_deg = 0.0
        self.last: DrinkRun | None = None
        self._command: Command | None = None  # the command that led to the state being entered

    # ------------------------------------------------------------------ declarations

    def transitions(self) -> list[Transition]:
        holding_cup, at_cup = self._holding_cup, self._open_hand_at_cup
        return [
            transition("drink", Core.IDLE, S.RETURNING, holding_cup),  # after an e-stop: put it back first
            transition("drink", Core.IDLE, S.LOOKING),
            transition("cancel", Core.IDLE, S.RETURNING, holding_cup),
            transition("cancel", Core.IDLE, S.RETURNING, at_cup),  # back out the way the hand came in
            transition("go", S.AT_LIPS, S.TILTING),
            transition("less", S.AT_LIPS, S.TILTING_BACK, lambda: self.tilt_deg > TILT_EPS_DEG),
            transition("less", S.AT_LIPS, S.MOVING_AWAY),  # upright already: no sip wanted
            # the flow's own triggers, fired when a step finishes
            transition("no_cup", S.LOOKING, Core.IDLE),
            transition("cup_found", S.LOOKING, S.GRASPING),
            transition("spoon_in_hand", S.LOOKING, S.CHANGING_TOOL),
            transition("spoon_away", S.CHANGING_TOOL, S.GRASPING),
            transition("grasped", S.GRASPING, S.CARRYING),
            transition("missed", S.GRASPING, S.RETURNING),
            transition("at_standoff", S.CARRYING, S.TO_LIPS),
            transition("at_lips", S.TO_LIPS, S.AT_LIPS),
            transition("tilted", S.TILTING, S.AT_LIPS),
            transition("upright", S.TILTING_BACK, S.MOVING_AWAY),
            transition("away", S.MOVING_AWAY, S.RETURNING),
            transition("face_lost", [S.CARRYING, S.TO_LIPS, S.AT_LIPS, S.TILTING], S.RETURNING),
            transition("returned", S.RETURNING, Core.IDLE),
        ]

    def step(self, state: StrEnum) -> Step | None:
        steps: dict[StrEnum, Step] = {
            S.LOOKING: self._look,
            S.CHANGING_TOOL: self._put_spoon_away,
            S.GRASPING: self._grasp,
            S.CARRYING: self._carry_to_face,
            S.TO_LIPS: self._to_lips,
            S.AT_LIPS: self._at_lips,
            S.TILTING: self._tilt,
            S.TILTING_BACK: self._tilt_back,
            S.MOVING_AWAY: self._move_away,
            S.RETURNING: self._return,
        }
        return steps.get(state)

    def prepare(self, command: Command) -> CommandKind | Outcome | None:
        state = self.ctx.state
        if command.kind is CommandKind.DRINK and state is Core.IDLE:
            self._command = command
        if command.kind is CommandKind.GO and state is S.AT_LIPS:
            settings = self.ctx.settings
            if self.tilt_deg >= settings.drink_tilt_max_deg - TILT_EPS_DEG:
                return (
                    False,
                    f"the cup is at its maximum tilt ({self.tilt_deg:.0f} of "
                    f"{settings.drink_tilt_max_deg:.0f} degrees): say less to tilt it back, or cancel",
                    "tilt_max",
                )
            self._command = command
        if command.kind is CommandKind.LESS and state not in {s.state for s in STATES}:
            return None  # not drinking: the feed flow's bite size
        return None

    def entered(self, before: StrEnum, after: StrEnum, trigger: str) -> None:
        if trigger == "drink" and after is S.LOOKING:
            command = self._command
            self.run = DrinkRun(
                drink_id=f"drink-{uuid.uuid4().hex[:12]}",
                started=self.ctx.now(),
                source=command.source.value if command else "",
                command_id=command.id if command else 0,
            )
            self.tilt_deg = 0.0
            self.ctx.reset_contact_peak()
        if trigger in ("cancel", "face_lost", "missed") and self.run is not None:
            # a step that named its reason first (an askew grasp) keeps it
            self.run.result = (
                self.run.result
                or {"cancel": "cancelled", "face_lost": "face_lost", "missed": "missed"}[trigger]
            )

    def waiting_for(self, state: StrEnum) -> str | None:
        if state is Core.IDLE and self._holding_cup():  # after a fault and a reset, or an e-stop
            return "cancel to put the cup back on the table (it is still in the hand)"
        if state is not S.AT_LIPS:
            return None
        s = self.ctx.settings
        if self.tilt_deg >= s.drink_tilt_max_deg - TILT_EPS_DEG:
            return f"less to tilt the cup back (it is at its maximum, {self.tilt_deg:.0f} degrees), or cancel"
        return (
            f"go to tilt the cup {s.drink_tilt_step_deg:.0f} degrees more (now {self.tilt_deg:.0f} of "
            f"{s.drink_tilt_max_deg:.0f}), less to tilt it back, cancel to stop"
        )

    def run_id(self) -> str | None:
        return self.run.drink_id if self.run else None

    def status_fields(self) -> dict[str, Any]:
        run = self.run or self.last
        cup = run.cup if run is not None else None
        return {
            "drink": {
                "drink_id": None if run is None else run.drink_id,
                "sub_task": SUB_TASKS.get(self.ctx.state),
                "tilt_deg": round(self.tilt_deg, 1),
                "tilt_max_deg": self.ctx.settings.drink_tilt_max_deg,
                # "less" tilts back only at the lips: not while tilting, moving away or returning
                "can_tilt_back": self.ctx.state is S.AT_LIPS and self.tilt_deg > TILT_EPS_DEG,
                # a drink that stopped before its end (a fault, an e-stop): not a "last drink" yet
                "under_way": self.run is not None,
                "holding_cup": self._holding_cup(),
                "sips": [] if run is None else list(run.sips),
                "cup": None
                if cup is None
                else {"position": _rounded(cup.axis_top), "bbox_px": list(cup.bbox_px), "stamp": cup.stamp},
            }
        }

    # ------------------------------------------------------------------ geometry of this robot

    def _frame(self, name: ToolName) -> FloatArray:
        frame = self.ctx.driver_info.tools.get(name)
        if frame is None:
            raise SafetyFault(f"this robot has no {name.value} tool point: it cannot hold a cup")
        return np.asarray(frame.offset, dtype=float)

    @property
    def held_frame(self) -> ToolFrame:
        """The rim point opposite the palm as this flow grasps: the driver's CUP_RIM frame, or that
        frame with the hand turned half a turn about its approach axis (``drink.hand_turned``). The
        table's poses (the transit, the grasp and putting it back) are this point's."""
        rim = self.ctx.driver_info.tools.get(ToolName.CUP_RIM)
        grasp = self.ctx.driver_info.tools.get(ToolName.GRASP)
        if rim is None or grasp is None:
            raise SafetyFault("this robot has no cup_rim and grasp tool points: it cannot hold a cup")
        return turned_half(rim, grasp) if self.ctx.config.drink.hand_turned else rim

    @property
    def rim_frame(self) -> ToolFrame:
        """The rim point that goes to the lips: ``held_frame`` moved ``drink.rim_azimuth_deg`` round
        the cup. Every motion of the held cup steers this point."""
        held = self.held_frame  # refuses a robot without cup_rim and grasp points
        grasp = self.ctx.driver_info.tools[ToolName.GRASP]
        return round_the_cup(held, grasp, self.ctx.config.drink.rim_azimuth_deg)

    def rim_pose_from_held(
        self, position: FloatArray, quaternion: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """The pose of ``rim_frame`` when ``held_frame`` is at (``position``, ``quaternion``): the same
        hand. The moves at the table keep the hand where the driver's own rim frame puts it, so the
        arm takes the cup as it did before the rim point was chosen (only the face's poses change)."""
        held = pose_from_rotation(position, quat_to_matrix(quaternion))
        pose = held @ np.linalg.inv(self.held_frame.offset) @ self.rim_frame.offset
        return pose[:3, 3], matrix_to_quat(pose[:3, :3])

    def _transit(self, run: DrinkRun) -> tuple[FloatArray, FloatArray]:
        """Between the table and the face, the hand as at the grasp (``held_frame``'s point on TRANSIT;
        the lips' rim point is round the cup from it: 29 mm at 45 degrees on the sim's 76 mm cup)."""
        assert run.approach is not None
        return self.rim_pose_from_held(TRANSIT, upright_toward(run.approach))

    @property
    def rim_kin(self) -> KinematicModel:
        return with_tool(self.ctx.kin, self.rim_frame)

    def _rim_from_axis(self) -> tuple[float, float]:
        """(cup radius, rim height over the grasp point), from the rim and grasp tool frames: the grasp
        point is on the cup's axis, the rim pivot on the rim, both in the hand."""
        rim, grasp = np.asarray(self.rim_frame.offset, dtype=float), self._frame(ToolName.GRASP)
        v = rim[:3, :3].T @ (rim[:3, 3] - grasp[:3, 3])
        return float(v[0]), float(v[2])

    def _rim_pose(self) -> FloatArray:
        return self.rim_kin.tool_pose(self.ctx.joint_positions())

    def _holding_cup(self) -> bool:
        state = tools.holding(self.ctx)
        return state.result is GripResult.HOLDING and state.holding is not ToolName.SPOON

    def _open_hand_at_cup(self) -> bool:
        """A reset stopped the empty hand during a drink that had seen its cup (an e-stop while the
        fingers were round it, letting an askew cup go, or backing out): straight home could sweep the
        cup over, so the return backs out along the approach first."""
        return self.ctx.displaced and self.run is not None and self.run.cup is not None

    def _require_run(self) -> DrinkRun:
        if self.run is None:
            raise SafetyFault("no drink is under way")
        return self.run

    async def _rim_move(self, name: str, goal: GoalProvider, **kwargs: Any) -> MotionResult | None:
        step = await self.ctx.move(self.ctx.motion(name, goal, frame=self.rim_frame, **kwargs))
        return step.result

    async def _rim_checked(self, name: str, goal: GoalProvider, **kwargs: Any) -> None:
        await self.ctx.go_checked(name, goal, frame=self.rim_frame, **kwargs)

    async def _carry_line(
        self, name: str, goal_position: FloatArray, quaternion: FloatArray
    ) -> MotionResult | None:
        """Upright along the straight line to ``goal_position``, waypoint by waypoint."""
        return await self._rim_move(name, self._carry_goal(goal_position, quaternion))

    def _carry_goal(
        self, goal_position: FloatArray, quaternion: FloatArray, spacing: float | None = None
    ) -> WaypointGoal:
        spacing = spacing or self.ctx.config.drink.waypoint_spacing_m
        start = self._rim_pose()[:3, 3]
        waypoints = carry_waypoints(start, goal_position, spacing)
        rim_kin = self.rim_kin
        return WaypointGoal(
            waypoints, quaternion, lambda: rim_kin.tool_pose(self.ctx.joint_positions())[:3, 3], spacing
        )

    async def _carry_checked(
        self, name: str, goal_position: FloatArray, quaternion: FloatArray, *, at_cup: bool = False
    ) -> None:
        """Upright along the straight line, waypoint by waypoint, and it must arrive (else a SafetyFault
        saying why it stopped). ``at_cup``: the open fingers going round the cup, on the line
        (ON_THE_LINE), slowly (AT_CUP_SPEED_MPS), waypoints AT_CUP_SPACING_M apart."""
        if not at_cup:
            goal = self._carry_goal(goal_position, quaternion)
            await self.ctx.go_checked(name, goal, frame=self.rim_frame)
            return
        goal = self._carry_goal(goal_position, quaternion, AT_CUP_SPACING_M)
        speed = min(self.ctx.settings.speed_near_mps, AT_CUP_SPEED_MPS)
        slow = replace(self.ctx.speed_profile(), far_speed=speed, near_speed=speed)
        await self.ctx.go_checked(name, goal, frame=self.rim_frame, tolerance=ON_THE_LINE, speed=slow)

    # ------------------------------------------------------------------ the mouth

    def _fresh_mouth(self) -> PlaneMouth | None:
        return self.sensing.mouth(self.ctx.now(), self.ctx.config.safety.mouth_max_age_s)

    def _toward_face(self, pose_of: Callable[[PlaneMouth], tuple[FloatArray, FloatArray]]) -> GoalProvider:
        """A goal that follows the mouth, and is None (the motion holds) without a fresh estimate."""

        def goal(_now: float) -> tuple[FloatArray, FloatArray] | None:
            mouth = self._fresh_mouth()
            return None if mouth is None else pose_of(mouth)

        return goal

    @contextlib.asynccontextmanager
    async def _tracking(self) -> AsyncIterator[None]:
        task = asyncio.get_running_loop().create_task(
            self.sensing.track_mouth(self.ctx), name="feedd-drink-mouth"
        )
        try:
            yield
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task

    async def _wait_for_mouth(self, within_s: float) -> PlaneMouth | None:
        deadline = self.ctx.now() + within_s
        while self.ctx.now() < deadline:
            mouth = self._fresh_mouth()
            if mouth is not None:
                return mouth
            await self.ctx.timers.next_tick()
        return None

    async def _face_lost(self, what: str) -> None:
        self.ctx.report_fault("face_lost", f"{what}: no fresh mouth estimate; the cup goes back")
        await self.ctx.fire("face_lost")

    # ------------------------------------------------------------------ the steps

    async def _look(self) -> None:
        ctx = self.ctx
        run = self._require_run()
        sighting = await self._find_cup()
        if sighting is None:
            reason = "there is no cup in view on the table"
            command = self._command
            if command is not None:
                # The drink is refused: nothing moved. Logged as every refusal is (a COMMAND event).
                refused = CommandResult(command, False, Core.IDLE.value, Core.IDLE.value, reason, "no_cup")
                ctx.publish(EventKind.COMMAND, **refused.as_dict())
            self.run = None
            await ctx.fire("no_cup")
            return
        self._aim(run, sighting)
        if tools.holding(ctx).holding is ToolName.SPOON:
            await ctx.next("spoon_in_hand", S.CHANGING_TOOL)
        else:
            await ctx.next("cup_found", S.GRASPING)

    async def _find_cup(self) -> CupSighting | None:
        try:
            return await self.sensing.find_cup(self.ctx)
        except BadInput:
            return None

    def _aim(self, run: DrinkRun, sighting: CupSighting) -> None:
        """Take the cup where ``sighting`` saw it: the grasp heading from the base through its axis."""
        run.cup = sighting
        offset = (
            TURNED_GRASP_HEADING_OFFSET_DEG if self.ctx.config.drink.hand_turned else GRASP_HEADING_OFFSET_DEG
        )
        heading = math.atan2(sighting.axis_top[1], sighting.axis_top[0]) + math.radians(offset)
        run.approach = np.array([math.cos(heading), math.sin(heading), 0.0])
        self.ctx.publish(
            EventKind.PERCEPTION,
            sensor="workspace",
            found=True,
            cup=_rounded(sighting.axis_top),
            bbox_px=list(sighting.bbox_px),
            frame_stamp=sighting.stamp,
        )

    async def _put_spoon_away(self) -> None:
        await tools.put_spoon_away(self.ctx)
        await self.ctx.next("spoon_away", S.GRASPING)

    def _ready_posture(self) -> FloatArray | None:
        """The null-space lean on the way to the ready pose (None: home's, as every other motion)."""
        drink = self.ctx.config.drink
        return np.array(drink.ready_posture, dtype=float) if drink.hand_turned else None

    def _ready_pose(self) -> tuple[FloatArray, FloatArray]:
        # The lips' rim point, as at the face: the wrist then takes the posture that turns the hand from
        # the grasp's heading to the face's (from the grasp's hand here, the carry to the stand-off
        # stalled on the fake arm with the 45-degree rim point).
        return standoff_pose(self.ctx.fallback_mouth(), READY_FACE_NORMAL, READY_DISTANCE_M)

    def _grasp_rim(self, run: DrinkRun) -> tuple[FloatArray, FloatArray]:
        """Where the rim pivot (``rim_frame``) is when the fingers are round the cup: the hand with
        ``held_frame`` on the grasp heading through the cup's axis (the far side from the palm)."""
        if run.cup is None or run.approach is None:
            raise SafetyFault("no cup was seen")
        radius, _ = self._rim_from_axis()
        return self.rim_pose_from_held(run.cup.axis_top + radius * run.approach, upright_toward(run.approach))

    async def _grasp(self) -> None:
        ctx = self.ctx
        run = self._require_run()
        assert run.approach is not None
        opened = await ctx.release()
        if opened.result is GripResult.FAILED:
            raise SafetyFault("the gripper did not open")
        home = ctx.kin.tool_pose(ctx.home_q)[:3, 3]
        if float(np.linalg.norm(ctx.tool_position() - home)) > 0.02:
            # A reset may have left the open hand at the cup: out of it first, then home (from the spoon
            # holder: home first)
            await self._back_out_of_cup(run)
            await ctx.go_checked("home", ctx.home_goal())
        await self._rim_checked("ready", fixed_goal(*self._ready_pose()), posture=self._ready_posture())
        await self._carry_checked("to_transit", *self._transit(run))
        radius, _ = self._rim_from_axis()
        for attempt in range(1, GRASP_ATTEMPTS + 1):
            at, quaternion = self._grasp_rim(run)
            above = at - PRE_GRASP_M * run.approach + np.array([0.0, 0.0, ABOVE_PRE_M])
            await self._rim_checked("above_cup", fixed_goal(above, quaternion))
            await self._carry_checked("to_cup", at - PRE_GRASP_M * run.approach, quaternion, at_cup=True)
            await self._carry_checked("round_cup", at, quaternion, at_cup=True)
            state = await ctx.grasp()
            ctx.publish_result(
                tools.ToolChange(ToolName.CUP_RIM.value, "take_cup", state.result.value, state.width)
            )
            if state.result is GripResult.FAILED:
                raise SafetyFault("the gripper failed while closing on the cup")
            if state.result is not GripResult.HOLDING:
                ctx.report_fault(
                    "cup_missed", "the fingers closed on nothing: the cup was not where it was seen"
                )
                await ctx.fire("missed")
                return
            if abs(state.width - 2.0 * radius) <= ctx.config.drink.grasp_width_tolerance_m:
                await self._carry_checked("lift_cup", at + np.array([0.0, 0.0, LIFT_M]), quaternion)
                await ctx.next("grasped", S.CARRYING)
                return
            # Askew: the rim is not where the hand's cup frame puts it, so the drink would miss the
            # lips. Let go where it stands (tipped a little, it rights itself), back out, look again.
            askew = (
                f"the fingers closed to {state.width * 1000:.0f} mm on a {2000 * radius:.0f} mm cup: "
                "it is held off its axis"
            )
            await self._let_go("let_go_askew", "an askew cup", width=state.width)
            await self._out_of_cup(run, at, quaternion)
            if attempt == GRASP_ATTEMPTS:
                ctx.report_fault("cup_grasp_askew", f"{askew} twice; the drink stops, the cup was let go")
                run.result = "grasp_askew"
                await ctx.fire("missed")
                return
            sighting = await self._find_cup()
            first = run.cup
            assert first is not None  # aimed before the first approach
            moved = (
                math.inf if sighting is None else float(np.linalg.norm(sighting.axis_top - first.axis_top))
            )
            if sighting is None or moved > REGRASP_MAX_MOVE_M:
                seen = "not seen again" if sighting is None else f"seen again {100 * moved:.0f} cm away"
                ctx.report_fault("cup_grasp_askew", f"{askew}; let go, the cup was {seen}: the drink stops")
                run.result = "grasp_askew"
                await ctx.fire("missed")
                return
            log.info("%s; taking it again", askew)
            self._aim(run, sighting)

    async def _carry_to_face(self) -> None:
        ctx = self.ctx
        run = self._require_run()
        assert run.approach is not None
        try:
            await self.sensing.calibrate_mouth(ctx)  # the cup is far from the face: the mouth is in view
        except BadInput as err:
            await self._face_lost(f"calibrating the mouth ({err.message})")
            return
        async with self._tracking():
            await self._carry_checked("to_transit", *self._transit(run))
            mouth = await self._wait_for_mouth(ctx.config.safety.face_lost_retreat_s)
            if mouth is None:
                await self._face_lost("carrying the cup")
                return
            standoff = ctx.config.drink.standoff_m
            position, quaternion = standoff_pose(mouth.position, mouth.face_normal, standoff)
            ctx.publish(
                EventKind.PERCEPTION,
                sensor="scene",
                found=True,
                mouth=_rounded(mouth.position),
                method="plane",
                face_normal=_rounded(mouth.face_normal),
                standoff=_rounded(position),
                frame_stamp=mouth.stamp,
            )
            result = await self._carry_line("to_standoff", position, quaternion)
        if result is MotionResult.GOAL_LOST:
            await self._face_lost("carrying the cup")
        elif result is MotionResult.REACHED:
            run.standoff_rim = self._rim_pose()[:3, 3].copy()
            await ctx.next("at_standoff", S.TO_LIPS)
        else:
            raise SafetyFault(f"to_standoff: {result.value if result else 'no result'}")

    async def _to_lips(self) -> None:
        ctx = self.ctx
        async with self._tracking():
            if await self._wait_for_mouth(ctx.config.safety.face_lost_retreat_s) is None:
                await self._face_lost("bringing the cup to the lips")
                return
            goal = self._toward_face(lambda m: lips_pose(m.position, m.face_normal))
            result = await self._rim_move("to_lips", goal, lost_grace=ctx.config.safety.face_lost_retreat_s)
        if result is MotionResult.REACHED:
            self._require_run().reached_lips = True
            await ctx.fire("at_lips")
        elif result is MotionResult.GOAL_LOST:
            await self._face_lost("bringing the cup to the lips")
        else:
            raise SafetyFault(f"to_lips: {result.value if result else 'no result'}")

    async def _at_lips(self) -> None:
        """Hold still at the lips, keeping the mouth estimate fresh for the next tilt."""
        async with self._tracking():
            await asyncio.Event().wait()

    def _upright(self) -> FloatArray:
        """The upright orientation with the rim's current heading (the tilt's axis is kept)."""
        rotation = self._rim_pose()[:3, :3]
        return upright_toward(horizontal_normal(rotation[:, 0]))

    async def _tilt(self) -> None:
        ctx = self.ctx
        run = self._require_run()
        s = ctx.settings
        target = min(self.tilt_deg + s.drink_tilt_step_deg, s.drink_tilt_max_deg)
        if run.sip is None:
            command = self._command
            truth = _cup_truth(ctx)
            run.sip = SipRun(
                index=len(run.sips) + 1,
                started=ctx.now(),
                source=command.source.value if command else "",
                command_id=command.id if command else 0,
                truth_start=None if truth is None else (truth.ml_drunk, truth.ml_spilled),
            )
        sip = run.sip
        async with self._tracking():
            # The tilt turns the cup about the rim at the lips: the rim does not move toward the face,
            # and the cup and the hand hide more of the face as it tilts. The sip's first step, from
            # upright, needs a fresh mouth (a hold while the face is looked for again, then the cup
            # goes back); each later one the mouth seen within TILT_MOUTH_MAX_AGE_S.
            if self.tilt_deg <= TILT_EPS_DEG:
                recent = await self._wait_for_mouth(ctx.config.safety.face_lost_retreat_s)
            else:
                recent = self.sensing.mouth(ctx.now(), TILT_MOUTH_MAX_AGE_S)
            if recent is None:
                await self._face_lost("tilting the cup")
                return
            pivot = self._rim_pose()[:3, 3]
            goal = TiltGoal(pivot, self._upright(), self.tilt_deg, target, ctx.config.drink.tilt_speed_dps)
            step = await ctx.move(ctx.motion("tilt", goal, frame=self.rim_frame))
        self.tilt_deg = tilt_of(self._rim_pose()[:3, :3])
        sip.tilts += 1
        sip.max_tilt = max(sip.max_tilt, self.tilt_deg)
        if step.result is not MotionResult.REACHED:
            result = step.result.value if step.result else "no result"
            raise SafetyFault(f"tilt: {result} {step.detail}".strip())
        await ctx.fire("tilted")

    async def _upright_again(self) -> None:
        """Tilt back to upright about the rim (never needs the mouth: it moves away from pouring)."""
        ctx = self.ctx
        current = tilt_of(self._rim_pose()[:3, :3])
        if current > TILT_EPS_DEG:
            pivot = self._rim_pose()[:3, 3]
            goal = TiltGoal(pivot, self._upright(), current, 0.0, ctx.config.drink.tilt_speed_dps * 2)
            await self._rim_checked("tilt_back", goal)
        self.tilt_deg = tilt_of(self._rim_pose()[:3, :3])

    def _end_sip(self, result: str) -> None:
        run = self.run
        if run is None or run.sip is None:
            return
        sip, run.sip = run.sip, None
        truth = _cup_truth(self.ctx)
        fields: dict[str, Any] = {}
        if truth is not None and sip.truth_start is not None:
            fields = {
                "ml": round(truth.ml_drunk - sip.truth_start[0], 1),
                "spilled_ml": round(truth.ml_spilled - sip.truth_start[1], 1),
            }
        mouth = self._fresh_mouth()
        result_event = Sip(
            drink_id=run.drink_id,
            sip_index=sip.index,
            tilt_deg=round(sip.max_tilt, 1),
            tilts=sip.tilts,
            duration_s=round(self.ctx.now() - sip.started, 2),
            result=result,
            source=sip.source,
            command_id=sip.command_id,
            mouth_estimate=None if mouth is None else _rounded(mouth.position),
            truth=fields,
            max_contact_n=self.ctx.contact_peak_n(),
        )
        self.ctx.reset_contact_peak()
        run.sips.append(result_event.as_event())
        self.ctx.publish_result(result_event)

    async def _tilt_back(self) -> None:
        await self._upright_again()
        await self.ctx.timers.sleep(SETTLE_AFTER_SIP_S)
        self._end_sip("sipped")
        await self.ctx.next("upright", S.MOVING_AWAY)

    async def _away_from_face(self) -> None:
        """Back along the rim's heading, upright, ``drink.standoff_m`` from where the rim is. Stopped on
        its way to the lips (never there), the cup goes back only as far as it came from the stand-off:
        backed the whole stand-off from there, the Panda's elbow and wrist met their limits (fake arm,
        45-degree rim point). Neither reads a mouth estimate (an old one may be far off)."""
        rim = self._rim_pose()
        heading = horizontal_normal(rim[:3, 0])
        distance = self.ctx.config.drink.standoff_m
        run = self.run
        if run is not None and run.standoff_rim is not None and not run.reached_lips:
            came = float((rim[:3, 3] - run.standoff_rim) @ heading)
            distance = min(distance, max(0.0, came))
        if distance > 0.005:
            back = rim[:3, 3] - distance * heading
            await self._carry_checked("away_from_face", back, upright_toward(heading))

    async def _move_away(self) -> None:
        await self._away_from_face()
        await self.ctx.next("away", S.RETURNING)

    def _near_face(self) -> bool:
        """The rim is closer to the mouth (last seen, however long ago) than the stand-off."""
        rim = self._rim_pose()[:3, 3]
        seen = self.sensing.mouth(self.ctx.now(), float("inf"))
        face = seen.position if seen is not None else self.ctx.face_point(self.ctx.now())
        limit = self.ctx.config.drink.standoff_m - 0.02
        return face is not None and float(np.linalg.norm(rim - face)) < limit

    async def _return(self) -> None:
        """From wherever the drink stopped: upright, away from the face, the cup back where it was
        taken and let go, the hand away from it, home. Never opens the fingers in mid-air."""
        ctx = self.ctx
        run = self.run
        cancelled = run is not None and run.result in ("cancelled", "face_lost")
        held = tools.holding(ctx)
        if held.holding is ToolName.SPOON:
            await ctx.go_checked(
                "up", fixed_goal(ctx.tool_position() + np.array([0.0, 0.0, 0.08]), _current_quat(ctx))
            )
        elif held.result is GripResult.HOLDING:
            await self._upright_again()
            if run is not None and run.sip is not None:
                await ctx.timers.sleep(SETTLE_AFTER_SIP_S)
                self._end_sip("cancelled" if cancelled else "sipped")
            if self._near_face():
                await self._away_from_face()
            await self._put_back(run)
        elif run is not None:
            await self._back_out_of_cup(run)  # empty hand near the cup (a cancel during the grasp)
        if held.holding is not ToolName.SPOON and run is not None and run.cup is not None:
            # Back the way the hand came: the transit, the ready pose, then home.
            transit = self._transit(run)
            if float(np.linalg.norm(self._rim_pose()[:3, 3] - transit[0])) > 0.02:
                await self._carry_checked("to_transit", *transit)
            await self._rim_checked("ready", fixed_goal(*self._ready_pose()), posture=self._ready_posture())
        step = await ctx.move(ctx.motion("home", ctx.home_goal()))
        if step.result is not MotionResult.REACHED:
            raise SafetyFault(f"could not get back home: {step.result}")
        ctx.arm_home()
        if run is not None:
            ctx.publish(
                EventKind.TOOL,
                tool=ToolName.CUP_RIM.value,
                action="drink_done",
                result=run.result or "done",
                width=tools.holding(ctx).width,
            )
        self.last, self.run = run, None
        self.tilt_deg = 0.0
        await ctx.fire("returned")

    async def _back_out_of_cup(self, run: DrinkRun) -> None:
        """An empty hand round or near the cup goes out the way the fingers came in, then up."""
        if run.cup is None or run.approach is None:
            return
        rim = self._rim_pose()[:3, 3]
        at, quaternion = self._grasp_rim(run)
        if float(np.linalg.norm(rim - at)) < PRE_GRASP_M + 0.03:
            await self._out_of_cup(run, at, quaternion)

    async def _out_of_cup(self, run: DrinkRun, at: FloatArray, quaternion: FloatArray) -> None:
        """From round the cup (the rim pivot at ``at``) back along the approach, then up: the way the
        open fingers came in."""
        assert run.approach is not None
        pre = at - PRE_GRASP_M * run.approach
        await self._carry_checked("off_cup", pre, quaternion, at_cup=True)
        await self._carry_checked("up_from_cup", pre + np.array([0.0, 0.0, ABOVE_PRE_M]), quaternion)

    async def _let_go(self, action: str, what: str, width: float | None = None) -> None:
        """Open the fingers and log it as ``action`` (with ``width``, default the opening reported)."""
        state = await self.ctx.release()
        reported = state.width if width is None else width
        self.ctx.publish_result(
            tools.ToolChange(ToolName.CUP_RIM.value, action, state.result.value, reported)
        )
        if state.result is GripResult.FAILED:
            raise SafetyFault(f"the gripper did not open to let {what} go")

    async def _put_back(self, run: DrinkRun | None) -> None:
        """Carry the cup upright to over where it stood, lower it onto the table, let go, back off."""
        rim = self._rim_pose()
        if run is None or run.cup is None or run.approach is None:
            # A cup held with no record of where it stood (after a restart): down where it is, slowly.
            raise SafetyFault("a cup is held but it is not known where it stood: put it down by hand")
        at, quaternion = self._grasp_rim(run)
        transit = self._transit(run)
        if rim[0, 3] > transit[0][0] or rim[2, 3] > at[2] + LIFT_M + 0.05:
            await self._carry_checked("to_transit", *transit)
        await self._carry_checked("over_spot", at + np.array([0.0, 0.0, LIFT_M]), quaternion)
        await self._carry_checked("put_down", at + np.array([0.0, 0.0, PUT_DOWN_CLEARANCE_M]), quaternion)
        await self._let_go("put_back_cup", "the cup")
        await self._out_of_cup(run, at, quaternion)

    def shutdown(self) -> None:
        self.run = None


def _current_quat(ctx: FlowContext) -> FloatArray:
    return matrix_to_quat(ctx.kin.tool_pose(ctx.joint_positions())[:3, :3])


FLOW = DrinkFlow
