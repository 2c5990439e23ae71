"""The give flow (the speech paper): "give me the red jar on the left".

The workspace camera looks at the table when the command is taken (not when the words were
parsed), the description is resolved against the object table then (feedd.scene.resolve), and a
description that is ambiguous, unknown, not in view or seen too long ago is refused with the reason
and what is there: nothing moves, and the refusal is a ``HandOver`` result in the log. Then: the spoon
is put in its holder if it is in the hand, the hand goes over the object, down, and grasps at the
segmentation centroid (the gripper must report HOLDING, else the hand opens, backs away and the
failure is reported), lifts, and carries it to the paper's hand-over pose (in front of the face, 300
mm down, forward to 250 mm from the body); there it waits for "open", releases and goes home.

Cancel never lets go: an object in the hand is carried back over its place and lowered onto the
table, still held, and the flow waits for "open" there. Why there: the object is then at rest on its
own place, away from the person, with nothing hanging in the air; "open" leaves it where it was
taken from, and the arm goes home. With nothing in the hand cancel goes home. E-stop halts the arm
where it is with the object held (the driver keeps the fingers closed); after reset, "open" releases
it and the arm goes home.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from feedd.commands import Command, CommandKind
from feedd.drivers.protocol import FloatArray, GripResult, ToolName
from feedd.errors import CommandRefused, FeeddError, SafetyFault
from feedd.events import EventKind
from feedd.flows import tools
from feedd.motion.handover import (
    ELONGATED_RATIO,
    HandoverPath,
    grasp_yaw,
    handover_path,
    pick_points,
    put_back_points,
    transit,
    turned_yaw,
    upright,
    yaw_of,
)
from feedd.motion.limits import SpeedProfile
from feedd.motion.motion import MotionResult, MotionStep, fixed_goal
from feedd.motion.planner import Tolerance
from feedd.motion.rotations import matrix_to_quat
from feedd.runtime.context import Flow, FlowContext, FlowResult, Outcome, Step
from feedd.runtime.machine import Core, StateSpec, Transition, transition
from feedd.scene.resolve import Refusal, resolve
from feedd.scene.table import SceneObject
from feedd.vision.calibration import (
    CalibrationError,
    MarkerView,
    fit_rigid_transform,
    marker_centroid,
    pose_error,
    three_point_calibration,
    turn_axis,
)
from feedd.vision.geometry import base_to_camera, camera_to_base
from feedd.vision.objects import TablePlane, deproject_image, fit_table_plane

if TYPE_CHECKING:
    from feedd.runtime.runtime import Runtime

# How long the table may have gone unseen for a description to be resolved against it.
MAX_TABLE_AGE_S = 3.0
WORKSPACE_RATE_HZ = 2.0  # while looking: one frame and its segmentation are enough
LOOK_TIMEOUT_S = 5.0
MAX_DESCRIPTION_CHARS = 200
FINGER_OPENING_M = 0.08  # the fingers open this wide (GripperState.width after a release)
FINGER_MARGIN_M = 0.01
TRANSIT_HEIGHT_M = 0.25  # the grasp point crosses the table this high: a held object clears the others
RELEASE_BACK_OFF_M = 0.05
HANDOVER_TABLE_CLEARANCE_M = 0.04  # up from what was let go, before going home


def not_handed_over(target: SceneObject, food: str) -> Refusal | None:
    """Why ``target`` (tapped or described) is not picked up, or None: a bowl is fed from, a cup is
    drunk from, and what is wider than the open fingers cannot be held (the drinking cup on its
    stand is seen as one grey object 89 mm across; a grasp at its centroid would tip the cup)."""
    if target.name == "bowl":
        return Refusal("not_seen", f"a bowl is fed from, not handed over: say feed me the {food}")
    if target.name == "cup":
        return Refusal("not_graspable", "a cup is drunk from, not handed over: say drink")
    widest = FINGER_OPENING_M - FINGER_MARGIN_M
    if target.width > widest:
        return Refusal(
            "not_graspable",
            f"the {target.spoken()} is {1000 * target.width:.0f} mm across: the fingers hold at most "
            f"{1000 * widest:.0f} mm",
        )
    return None


class GiveState(StrEnum):
    FINDING_OBJECT = "finding_object"
    GIVE_STOWING_SPOON = "give_stowing_spoon"
    PICKING_OBJECT = "picking_object"
    CARRYING_OBJECT = "carrying_object"
    WAITING_OPEN = "waiting_open"
    RELEASING_OBJECT = "releasing_object"
    GIVE_HOMING = "give_homing"
    PUTTING_OBJECT_BACK = "putting_object_back"
    CALIBRATING_CAMERA = "calibrating_workspace_camera"


S = GiveState

STATES: tuple[StateSpec, ...] = (
    StateSpec(S.FINDING_OBJECT, "looking at the table for the object", busy=True, cancel_to=Core.IDLE),
    StateSpec(
        S.GIVE_STOWING_SPOON,
        "putting the spoon in its holder",
        moving=True,
        gated=True,
        cancel_to=S.PUTTING_OBJECT_BACK,
    ),
    StateSpec(
        S.PICKING_OBJECT, "picking up the object", moving=True, gated=True, cancel_to=S.PUTTING_OBJECT_BACK
    ),
    StateSpec(
        S.CARRYING_OBJECT,
        "bringing the object to you",
        moving=True,
        gated=True,
        cancel_to=S.PUTTING_OBJECT_BACK,
    ),
    StateSpec(
        S.WAITING_OPEN,
        "holding the object for you",
        cancel_to=S.PUTTING_OBJECT_BACK,
        waits_for='"open" to let go of it (cancel puts it back on the table)',
    ),
    # These always finish: cancel is refused there.
    StateSpec(S.RELEASING_OBJECT, "letting go of the object", busy=True),
    StateSpec(S.GIVE_HOMING, "going home", moving=True, gated=True),
    StateSpec(S.PUTTING_OBJECT_BACK, "putting the object back on the table", moving=True),
    StateSpec(
        S.CALIBRATING_CAMERA,
        "calibrating the workspace camera (three points)",
        moving=True,
        cancel_to=S.GIVE_HOMING,
    ),
)

REFUSALS: dict[tuple[CommandKind, str], str] = {
    (CommandKind.OPEN, Core.IDLE): "there is nothing in the gripper to release",
    (CommandKind.CANCEL, S.RELEASING_OBJECT): "letting go already; then the arm goes home",
    (CommandKind.CANCEL, S.GIVE_HOMING): "already going home",
    (CommandKind.CANCEL, S.PUTTING_OBJECT_BACK): "putting the object back on the table; this always finishes",
    **{
        (CommandKind.GIVE, s.state): "one object at a time: finish this hand-over (or cancel) first"
        for s in STATES
    },
    **{
        (CommandKind.OPEN, s.state): 'the gripper opens only at the hand-over, when you say "open"'
        for s in STATES
        if s.state is not S.WAITING_OPEN
    },
}


@dataclass(frozen=True)
class HandOver(FlowResult):
    """One give command: handed over, refused (with the reason), grasp failed, or put back."""

    event_kind: ClassVar[EventKind] = EventKind.HANDOVER
    give_id: int
    object: str | None  # what was asked for, as the table names it ("red jar"); None when refused early
    object_id: int | None
    description: str | None
    success: bool
    result: str  # handed_over, refused, grasp_failed, put_back, cancelled
    code: str  # a refusal's stable code: ambiguous, not_seen, no_objects, stale, unclear, wrong_side,
    # not_graspable
    reason: str
    source: str
    command_id: int
    position: list[float] | None  # where the table saw it (base frame, m)
    seen: list[str]  # what the table held when the description was resolved ("red jar (left)", ...)
    duration_s: float
    to_person_s: float | None  # from the command to the arrival at the hand-over pose
    waited_open_s: float | None
    truth: dict[str, Any] = field(default_factory=dict)


@dataclass
class GiveRun:
    """The hand-over in progress."""

    command: Command
    started: float
    target: SceneObject | None = None
    stage: str = "finding"
    result: str = ""
    code: str = ""
    reason: str = ""
    holding: bool = False  # an object is in the fingers
    at_table: bool = False  # put back: resting on its place, still held
    yaw: float = 0.0
    arrived: float | None = None
    handed_over: bool = False
    truth: dict[str, Any] = field(default_factory=dict)  # the sim's, when the object was chosen
    seen: list[str] = field(default_factory=list)


def _rounded(v: FloatArray | None) -> list[float] | None:
    return None if v is None else [round(float(x), 4) for x in v]


class GiveFlow(Flow):
    name = "give"
    states = STATES
    commands = frozenset({CommandKind.GIVE, CommandKind.OPEN})
    hold_cancel_to = S.PUTTING_OBJECT_BACK
    refusals = REFUSALS

    def __init__(self, ctx: FlowContext) -> None:
        super().__init__(ctx)
        self.run: GiveRun | None = None
        self.last: GiveRun | None = None
        self._runs = 0
        self._calibration: asyncio.Future[WorkspaceCalibration] | None = None
        self._calibration_points = 3
        self.camera_calibration: WorkspaceCalibration | None = None

    # ------------------------------------------------------------------ declarations

    def transitions(self) -> list[Transition]:
        return [
            transition("give", Core.IDLE, S.FINDING_OBJECT, lambda: self.run is not None),
            transition("open", S.WAITING_OPEN, S.RELEASING_OBJECT),
            # After an e-stop and reset the object may still be in the hand: "open" lets go of it.
            transition("open", Core.IDLE, S.RELEASING_OBJECT, self._holding_object),
            transition("not_found", S.FINDING_OBJECT, Core.IDLE),
            transition("found_spoon", S.FINDING_OBJECT, S.GIVE_STOWING_SPOON),
            transition("found", S.FINDING_OBJECT, S.PICKING_OBJECT),
            transition("stowed", S.GIVE_STOWING_SPOON, S.PICKING_OBJECT),
            transition("picked", S.PICKING_OBJECT, S.CARRYING_OBJECT),
            transition("grasp_failed", S.PICKING_OBJECT, S.GIVE_HOMING),
            transition("at_person", S.CARRYING_OBJECT, S.WAITING_OPEN),
            transition("released", S.RELEASING_OBJECT, S.GIVE_HOMING),
            transition("put_back", S.PUTTING_OBJECT_BACK, S.WAITING_OPEN),
            transition("put_back_empty", S.PUTTING_OBJECT_BACK, Core.IDLE),
            transition("homed", S.GIVE_HOMING, Core.IDLE),
            transition(
                "calibrate_camera", Core.IDLE, S.CALIBRATING_CAMERA, lambda: self._calibration is not None
            ),
            transition("camera_calibrated", S.CALIBRATING_CAMERA, Core.IDLE),
        ]

    def step(self, state: StrEnum) -> Step | None:
        steps: dict[StrEnum, Step] = {
            S.FINDING_OBJECT: self._find,
            S.GIVE_STOWING_SPOON: self._stow_spoon,
            S.PICKING_OBJECT: self._pick,
            S.CARRYING_OBJECT: self._carry,
            S.WAITING_OPEN: self._wait_open,
            S.RELEASING_OBJECT: self._release,
            S.GIVE_HOMING: self._home,
            S.PUTTING_OBJECT_BACK: self._put_back,
            S.CALIBRATING_CAMERA: self._calibrate_camera,
        }
        return steps.get(state)

    def prepare(self, command: Command) -> CommandKind | Outcome | None:
        if command.kind is CommandKind.OPEN and self.ctx.state is Core.IDLE and self.run is None:
            # An object left in the hand by an e-stop: take it over as a run so "open" can finish it.
            if self._holding_object():
                self.run = GiveRun(command, self.ctx.now(), stage="holding", holding=True)
            return None
        if command.kind is not CommandKind.GIVE:
            return None
        if self.ctx.state is not Core.IDLE:
            return None  # refused by the machine with the flow's reason
        if ToolName.GRASP not in self.ctx.driver_info.tools:
            return False, "this robot has no gripper to hand things over with", "not_available"
        description = command.args.get("description")
        object_id = command.args.get("object_id")
        if object_id is not None and (isinstance(object_id, bool) or not isinstance(object_id, int)):
            return False, "object_id must be the integer id of an object in the table", "bad_input"
        if object_id is None and (not isinstance(description, str) or not description.strip()):
            return False, 'say which object: "give me the red jar"', "bad_input"
        if isinstance(description, str) and len(description) > MAX_DESCRIPTION_CHARS:
            return False, f"a description is at most {MAX_DESCRIPTION_CHARS} characters", "bad_input"
        if self._holding_object():
            return False, 'something is still in the gripper: say "open" first', "command_refused"
        self.run = GiveRun(command, self.ctx.now())
        return None

    def entered(self, before: StrEnum, after: StrEnum, trigger: str) -> None:
        run = self.run
        if run is None:
            return
        if trigger == "cancel" and after is Core.IDLE:
            self._finish(run, "cancelled", "cancelled before anything moved")
        elif trigger == "estop":
            # The arm halts where it is; what is in the fingers stays there (never let go by a stop).
            self._finish(
                run,
                "estopped",
                "stopped by the emergency stop" + (", still holding it" if run.holding else ""),
            )
        elif trigger == "fail":
            self._finish(run, "fault", "stopped on a fault" + (", still holding it" if run.holding else ""))
        if after is Core.IDLE and trigger != "give":
            self.last, self.run = run, None

    def waiting_for(self, state: StrEnum) -> str | None:
        if state is Core.IDLE and self._holding_object():
            return 'say "open" to let go of what is in the gripper'
        return None

    def status_fields(self) -> dict[str, Any]:
        run = self.run or self.last
        target = run.target if run else None
        return {
            "give": {
                "object": target.spoken() if target else None,
                "object_id": target.id if target else None,
                "stage": run.stage if run else None,
                "handed_over": bool(run and run.handed_over),
                "holding": bool(run and run.holding),
                "result": run.result if run else None,
                "code": run.code if run else None,
                "reason": run.reason if run else None,
            }
        }

    # ------------------------------------------------------------------ helpers

    def _holding_object(self) -> bool:
        try:
            state = tools.holding(self.ctx)
        except Exception:  # a driver without a gripper
            return False
        return state.result is GripResult.HOLDING and state.holding is None

    def _require(self) -> GiveRun:
        if self.run is None:
            raise SafetyFault("no hand-over in progress")
        return self.run

    def _grasp_offset(self) -> FloatArray:
        frame = self.ctx.driver_info.tools.get(ToolName.GRASP)
        if frame is None:
            raise SafetyFault("the driver names no grasp point")
        return np.asarray(frame.offset, dtype=float)

    async def _move(
        self, name: str, position: FloatArray, yaw: float, *, posture: FloatArray | None = None
    ) -> MotionStep:
        """The grasp point to ``position``, upright at ``yaw`` (the workspace box holds that point)."""
        goal = fixed_goal(position, matrix_to_quat(upright(yaw)))
        step = await self.ctx.move(self.ctx.motion(name, goal, tool=ToolName.GRASP, posture=posture))
        if step.result is not MotionResult.REACHED:
            result = step.result.value if step.result else "no result"
            raise SafetyFault(f"{name}: {result} {step.detail}".strip())
        return step

    async def _travel(self, name: str, to: FloatArray, yaw_at: Callable[[FloatArray], float]) -> None:
        """To ``to`` by way of a transit over the table round the base, then straight down to it."""
        here, _ = self._grasp_here()
        ws = self.ctx.config.safety
        for i, point in enumerate(
            transit(
                here, to, height=max(TRANSIT_HEIGHT_M, float(to[2])), min_radius=ws.base_keep_away_m + 0.12
            )
        ):
            await self._move(f"{name}_transit_{i + 1}", point, yaw_at(point))
        await self._move(name, to, yaw_at(to))

    def _path(self) -> HandoverPath:
        cfg = self.ctx.config
        return handover_path(
            cfg.poses.delivery_fallback,
            cfg.inputs.speech.person_facing,
            down_m=cfg.give.handover_down_m,
            from_body_m=cfg.give.handover_from_body_m,
        )

    def _home_grasp(self) -> FloatArray:
        """The grasp frame's pose with the arm at home."""
        ctx = self.ctx
        pose: FloatArray = ctx.kin.tool_pose(ctx.home_q) @ self._grasp_offset()
        return pose

    def _yaw_at(self, run: GiveRun, point: FloatArray) -> float:
        """The wrist yaw at ``point`` that keeps the grasp's yaw relative to the arm."""
        place = run.target.position if run.target is not None else point
        return turned_yaw(run.yaw, place, point)

    def _truth(self, target: SceneObject | None) -> dict[str, Any]:
        """The object's true identity and the table's position error (the sim's; evaluation only)."""
        truth = self.ctx.ground_truth
        objects = getattr(truth, "objects", None)
        if target is None or objects is None:
            return {}
        found = objects()
        if not found:
            return {}
        nearest = min(found, key=lambda o: float(np.linalg.norm(np.asarray(o.centre) - target.position)))
        error = float(np.linalg.norm(np.asarray(nearest.centre) - target.position))
        return {"true_object": nearest.name, "true_body": nearest.body, "position_error_m": round(error, 4)}

    def _finish(self, run: GiveRun, result: str, reason: str = "") -> None:
        """Publish the run's HandOver once, and keep it for the status."""
        if run.result:
            return
        run.result, run.reason = result, reason
        run.stage = result
        now = self.ctx.now()
        target = run.target
        self._runs += 1
        self.ctx.publish_result(
            HandOver(
                give_id=self._runs,
                object=target.spoken() if target else None,
                object_id=target.id if target else None,
                description=run.command.args.get("description"),
                success=result == "handed_over",
                result=result,
                code=run.code,
                reason=reason,
                source=run.command.source.value,
                command_id=run.command.id,
                position=_rounded(target.position) if target else None,
                seen=run.seen,
                duration_s=round(now - run.started, 3),
                to_person_s=None if run.arrived is None else round(run.arrived - run.started, 3),
                waited_open_s=None
                if run.arrived is None or result != "handed_over"
                else round(now - run.arrived, 3),
                truth=run.truth,
            )
        )
        self.last = run

    # ------------------------------------------------------------------ the steps

    async def _find(self) -> None:
        ctx = self.ctx
        run = self._require()
        run.stage = "finding"
        seen = await ctx.look_at_table(run.started, hz=WORKSPACE_RATE_HZ, timeout_s=LOOK_TIMEOUT_S)
        run.seen = [f"{o.spoken()} ({o.side})" for o in sorted(seen, key=lambda o: o.id)]
        chosen = self._choose(run, seen)
        if isinstance(chosen, Refusal):
            await self._refuse(run, chosen)
            return
        refusal = not_handed_over(chosen, _food_word(run))
        if refusal is not None:
            await self._refuse(run, refusal)
            return
        run.target = chosen
        run.truth = self._truth(chosen)
        home = self._home_grasp()
        run.yaw = grasp_yaw(
            turned_yaw(yaw_of(home[:3, :3]), home[:3, 3], chosen.position),
            long_axis=chosen.long_axis,
            # Across its short side when it is long, or when its long side would not fit in the fingers.
            elongated=chosen.length >= ELONGATED_RATIO * max(chosen.width, 1e-3)
            or chosen.length > FINGER_OPENING_M - FINGER_MARGIN_M,
        )
        spoon = tools.holding(ctx).holding is ToolName.SPOON
        if spoon:
            await ctx.next("found_spoon", S.GIVE_STOWING_SPOON)
        else:
            await ctx.next("found", S.PICKING_OBJECT)

    async def _refuse(self, run: GiveRun, refusal: Refusal) -> None:
        """Nothing moves; the refusal and its reason are the run's HandOver, in the log."""
        run.code = refusal.code
        self._finish(run, "refused", refusal.reason)
        await self.ctx.fire("not_found")

    def _choose(self, run: GiveRun, seen: tuple[SceneObject, ...]) -> SceneObject | Refusal:
        object_id = run.command.args.get("object_id")
        if object_id is not None:
            tapped = next((o for o in seen if o.id == object_id), None)
            if tapped is None:
                return Refusal("not_seen", f"object {object_id} is not on the table any more")
            if tapped.age > MAX_TABLE_AGE_S:
                return Refusal("stale", f"I last saw the {tapped.spoken()} {tapped.age:.0f} s ago")
            return tapped
        speech = self.ctx.config.inputs.speech
        return resolve(
            str(run.command.args["description"]),
            seen,
            self.ctx.now(),
            person_facing=speech.person_facing,
            max_age_s=MAX_TABLE_AGE_S,
            min_lateral_separation_m=speech.min_lateral_separation_m,
        )

    async def _recover_home(self) -> None:
        """After a reset the arm is wherever it stopped: home first, slowly."""
        ctx = self.ctx
        if not ctx.displaced:
            return
        s = ctx.settings
        slow = min(s.speed_near_mps, 0.03)
        await ctx.go_checked(
            "home",
            ctx.home_goal(),
            speed=SpeedProfile(far_speed=slow, near_speed=slow, far_distance=s.near_face_m),
        )
        ctx.arm_home()

    async def _stow_spoon(self) -> None:
        run = self._require()
        run.stage = "stowing_spoon"
        await self._recover_home()
        await tools.put_spoon_away(self.ctx)
        await self.ctx.next("stowed", S.PICKING_OBJECT)

    async def _pick(self) -> None:
        ctx = self.ctx
        run = self._require()
        target = run.target
        if target is None:
            raise SafetyFault("no object to pick up")
        run.stage = "picking"
        points = pick_points(target.position, target.height, lift_m=ctx.config.give.lift_m)
        if run.holding and self._holding_object():
            # Resumed after a pause with the object in the fingers: lift it, never open them.
            await self._move("lift", points.lifted, run.yaw)
            await ctx.next("picked", S.CARRYING_OBJECT)
            return
        await self._recover_home()
        await ctx.release()  # open the fingers wide before going down
        await self._travel("above_object", points.above, lambda p: self._yaw_at(run, p))
        await self._move("to_object", points.grasp, run.yaw)
        grip = await ctx.grasp()
        if grip.result is not GripResult.HOLDING:
            run.stage = "grasp_failed"
            await ctx.release()
            await self._move("back_off", points.above, run.yaw)
            self._finish(run, "grasp_failed", f"the gripper closed on nothing ({grip.result.value})")
            await ctx.next("grasp_failed", S.GIVE_HOMING)
            return
        run.holding = True
        ctx.publish(
            EventKind.TOOL,
            action="grasped",
            tool="object",
            object=target.spoken(),
            width=round(grip.width, 4),
        )
        await self._move("lift", points.lifted, run.yaw)
        await ctx.next("picked", S.CARRYING_OBJECT)

    async def _carry(self) -> None:
        run = self._require()
        run.stage = "carrying"
        path = self._path()
        target = run.target
        if target is not None:
            # 300 mm down, or less when what hangs below the fingers would reach the table (a bottle
            # held by its neck): the object's bottom stays HANDOVER_TABLE_CLEARANCE_M above it.
            table = float(target.position[2]) - target.height / 2
            hang = self._grasp_z(run) - table
            floor = table + hang + HANDOVER_TABLE_CLEARANCE_M
            path = HandoverPath(
                path.face,
                np.array([*path.lowered[:2], max(path.lowered[2], floor)]),
                np.array([*path.handover[:2], max(path.handover[2], floor)]),
            )
        await self._travel("to_person", path.face, lambda p: self._yaw_at(run, p))
        await self._move("down", path.lowered, self._yaw_at(run, path.lowered))
        await self._move("forward", path.handover, self._yaw_at(run, path.handover))
        run.arrived = self.ctx.now()
        await self.ctx.fire("at_person")

    async def _wait_open(self) -> None:
        run = self._require()
        run.stage = "waiting_open_at_table" if run.at_table else "waiting_open"

    async def _release(self) -> None:
        ctx = self.ctx
        run = self._require()
        run.stage = "releasing"
        state = await ctx.release()
        if state.result is GripResult.FAILED:
            raise SafetyFault("the gripper did not open")
        run.holding = False
        target = run.target
        ctx.publish(
            EventKind.TOOL, action="released", tool="object", object=target.spoken() if target else None
        )
        if run.target is None:
            self._finish(run, "released", 'let go on "open" after a stop, where the arm stood')
        elif run.at_table:
            self._finish(run, "put_back", "cancelled: put back on the table")
        else:
            run.handed_over = True
            self._finish(run, "handed_over")
        # Up and away first: the fingers are around what is now the person's (or the table's).
        position, yaw = self._grasp_here()
        await self._move("back_off", position + np.array([0.0, 0.0, RELEASE_BACK_OFF_M]), yaw)
        await ctx.next("released", S.GIVE_HOMING)

    async def _home(self) -> None:
        ctx = self.ctx
        run = self.run
        if run is not None:
            run.stage = "going_home"
        await ctx.go_checked("home", ctx.home_goal())
        ctx.arm_home()
        await ctx.fire("homed")

    async def _put_back(self) -> None:
        ctx = self.ctx
        run = self._require()
        run.stage = "putting_back"
        holding = self._holding_object()
        run.holding = holding
        if not holding:
            self._finish(run, "cancelled", "cancelled: nothing in the hand")
            await ctx.go_checked("home", ctx.home_goal())
            ctx.arm_home()
            await ctx.fire("put_back_empty")
            return
        target = run.target
        if target is not None and not run.at_table:
            above, place = put_back_points(target.position, target.height)
            # Straight up first when below the height it crosses the table at, then over the place, down.
            here, yaw = self._grasp_here()
            if here[2] < above[2]:
                await self._move("lift", np.array([here[0], here[1], above[2]]), yaw)
            await self._travel("over_place", above, lambda p: self._yaw_at(run, p))
            await self._move("down_to_place", place, run.yaw)
            run.at_table = True
        await ctx.fire("put_back")

    async def _calibrate_camera(self) -> None:
        """The paper's three points (or more): the grasp point to each point over the table, the
        hand turned through several headings there with the spoon in it, the spoon found in the
        workspace camera's depth against the empty table, the turn's axis fitted (the camera's
        point), Kabsch on the pairs, and home again."""
        ctx = self.ctx
        future = self._calibration
        count = self._calibration_points
        try:
            # The spoon is the marker: it sticks out beyond the wrist, where the camera sees it.
            if tools.holding(ctx).holding is not ToolName.SPOON and ctx.driver_info.spoon_holder is None:
                raise CalibrationError("the spoon is the marker: it is not in the hand, and no holder has it")
            await tools.take_spoon(ctx)
            await ctx.go_checked("home", ctx.home_goal())
            ctx.set_camera("workspace", CALIBRATION_RATE_HZ)
            reference = await ctx.fresh_frame("workspace", ctx.now())
            depth = reference.depth
            if depth is None:
                raise CalibrationError("the workspace camera gives no depth")
            # The table in the optical frame, seen with the arm at home (out of the view).
            table = await ctx.off_loop(lambda: fit_table_plane(*deproject_image(depth, reference.intrinsics)))
            home = self._home_grasp()
            yaw0 = yaw_of(home[:3, :3])
            looks: list[PointLooks] = []
            for i, point in enumerate(calibration_points(reference.camera_pose, count)):
                base_yaw = turned_yaw(yaw0, home[:3, 3], point)
                await self._travel(
                    f"calibration_point_{i + 1}", point, lambda p: turned_yaw(yaw0, home[:3, 3], p)
                )
                views: list[MarkerView | None] = []
                yaws: list[float] = []
                at: list[FloatArray] = []
                for k, (offset, look) in enumerate(CALIBRATION_SWEEP):
                    name = f"calibration_turn_{i + 1}_{k + 1}"
                    if not look:  # back to the heading it came with, the arm's posture home's again
                        last = k == len(CALIBRATION_SWEEP) - 1
                        posture = None if last else ctx.joint_positions()
                        await self._move(name, point, base_yaw + offset, posture=posture)
                        continue
                    # The arm held as it is (its posture the goal's): only the wrist turns. A heading
                    # the wrist cannot reach is left out.
                    goal = fixed_goal(point, matrix_to_quat(upright(base_yaw + offset)))
                    motion = ctx.motion(name, goal, tool=ToolName.GRASP, posture=ctx.joint_positions())
                    motion.tolerance = TURN_TOLERANCE
                    if (await ctx.move(motion)).result is not MotionResult.REACHED:
                        continue
                    await ctx.timers.sleep(CALIBRATION_SETTLE_S)
                    frame = await ctx.fresh_frame("workspace", ctx.now())
                    here, yaw = self._grasp_here()
                    band_top = float(here[2]) - MARKER_BELOW_GRASP_M
                    views.append(
                        await ctx.off_loop(marker_centroid, frame, depth, table, MARKER_LOW_M, band_top)
                    )
                    yaws.append(yaw)
                    at.append(here)
                if len(at) < 2:
                    raise CalibrationError(f"point {i + 1}: the wrist reached fewer than two headings")
                looks.append(PointLooks(views, yaws, at))
            ctx.set_camera("workspace", 0.0)
            truth = reference.camera_pose if ctx.driver_info.simulated else None
            seen, known, headings = await ctx.off_loop(solve_points, looks, table)
            result = await ctx.off_loop(evaluate_calibration, seen, known, truth, headings)
            self.camera_calibration = result
            ctx.publish(EventKind.PERCEPTION, sensor="workspace_calibration", **result.as_dict())
            await self._travel("home_above", home[:3, 3], lambda p: turned_yaw(yaw0, home[:3, 3], p))
            await ctx.go_checked("home", ctx.home_goal())
            ctx.arm_home()
            if future is not None and not future.done():
                future.set_result(result)
        except CalibrationError as err:
            # The marker was not found: no fault (nothing is wrong with the arm); home, and say why.
            ctx.set_camera("workspace", 0.0)
            if future is not None and not future.done():
                future.set_exception(err)
            self._calibration = None
            await ctx.go_checked("home", ctx.home_goal())
            ctx.arm_home()
            await ctx.fire("camera_calibrated")
            return
        except BaseException as err:
            ctx.set_camera("workspace", 0.0)
            if future is not None and not future.done():
                future.set_exception(
                    err if isinstance(err, Exception) else SafetyFault("calibration stopped")
                )
            raise
        finally:
            self._calibration = None
        await ctx.fire("camera_calibrated")

    def _grasp_z(self, run: GiveRun) -> float:
        """The grasp point's height at the grasp (where the object was held from)."""
        target = run.target
        if target is None:
            return 0.0
        return float(pick_points(target.position, target.height, lift_m=0.0).grasp[2])

    def _grasp_here(self) -> tuple[FloatArray, float]:
        """Where the grasp point is now, and its yaw."""
        ctx = self.ctx
        pose = ctx.kin.tool_pose(ctx.joint_positions()) @ self._grasp_offset()
        return pose[:3, 3].copy(), yaw_of(pose[:3, :3])


def _food_word(run: GiveRun) -> str:
    words = str(run.command.args.get("description") or "").split()
    return words[-1] if words else "food"


# ---------------------------------------------------------------------- camera-to-robot calibration

# The grasp point this high over the table (z = 0 of the base frame): the spoon, 3 cm lower in the
# fingers and 15 cm out, sweeps above everything on the table (the cup on its stand is 22 cm).
CALIBRATION_HEIGHT_M = 0.26
CALIBRATION_SPREAD_M = 0.10  # the triangle's half-size on the table
CALIBRATION_SETTLE_S = 0.3
# As when looking for an object: faster, and the segmentation each frame gets trips the watchdog.
CALIBRATION_RATE_HZ = WORKSPACE_RATE_HZ
# The headings the hand turns through at each point (from the one the arm arrives with; looked at or
# only passed): the wrist and the arm above it hide the spoon in some, which ones depending on the
# point; the last joint reaches about 100 degrees one way and 200 the other from there. No turn is
# over 90 degrees (a half turn has no shortest way), and the wrist comes back before the transit.
CALIBRATION_SWEEP: tuple[tuple[float, bool], ...] = tuple(
    (math.radians(d), look)
    for d, look in (
        *((0, True), (30, True), (60, True), (90, True), (120, True), (150, True), (180, True)),
        *((90, False), (0, False), (-30, True), (-60, True), (-90, True), (0, False)),
    )
)
MARKER_LOW_M = 0.01  # above the table: the table's own depth noise is not the spoon
# Below the grasp point by this much: the fingertips (1 cm below it) and the hand above are left out.
MARKER_BELOW_GRASP_M = 0.015
MAX_CALIBRATION_POINTS = 6
# The turns end closer to their goal than a transit: what is left is taken off (solve_points).
TURN_TOLERANCE = Tolerance(position=0.0015, rotation=math.radians(1.0))


@dataclass(frozen=True)
class PointLooks:
    """What the camera saw at one calibration point, heading by heading, and where the arm was."""

    views: list[MarkerView | None]
    yaws: list[float]  # rad, the grasp frame's heading (the arm's)
    at: list[FloatArray]  # the grasp point (the arm's, base frame)


def solve_points(
    looks: list[PointLooks], table: TablePlane
) -> tuple[list[FloatArray], list[FloatArray], list[int]]:
    """Each point's pair (camera, base), in two passes: the turn axes as seen, a first fit, then the
    axes again with each view's few millimetres of arm offset (the arm's, taken into the camera by
    that first fit's rotation) taken off. The base point is where the arm was on average."""
    known = [np.mean(look.at, axis=0) for look in looks]
    rotation: FloatArray | None = None
    for _ in range(2):
        seen, headings = [], []
        for i, (look, centre) in enumerate(zip(looks, known, strict=True)):
            shifts = None if rotation is None else [rotation.T @ (a - centre) for a in look.at]
            try:
                axis = turn_axis(look.views, look.yaws, table, float(centre[2]), shifts)
            except CalibrationError as err:
                raise CalibrationError(f"point {i + 1}: {err}") from None
            seen.append(axis.point)
            headings.append(len(axis.used))
        rotation = fit_rigid_transform(np.array(seen), np.array(known)).base_from_camera[:3, :3]
    return seen, known, headings


@dataclass(frozen=True)
class WorkspaceCalibration:
    """The three-point fit, and its error against the sim's camera pose (evaluation only)."""

    base_from_camera: FloatArray
    points_in_base: list[list[float]]
    points_in_camera: list[list[float]]
    residual_rms_m: float
    rotation_error_deg: float | None
    translation_error_m: float | None
    error_at_table_m: float | None  # the fit vs the true pose, at the table's centre under the camera
    # Per point: how far the camera's point, taken through the true pose, is from the arm's (sim only).
    point_errors_m: list[float] | None = None
    headings_used: list[int] = field(default_factory=list)  # per point, of CALIBRATION_SWEEP

    def as_dict(self) -> dict[str, Any]:
        # The figures first: the dashboard shows the first few numbers.
        return {
            "residual_rms_mm": round(1000 * self.residual_rms_m, 1),
            "rotation_error_deg": None
            if self.rotation_error_deg is None
            else round(self.rotation_error_deg, 2),
            "translation_error_mm": None
            if self.translation_error_m is None
            else round(1000 * self.translation_error_m, 1),
            "error_at_table_mm": None
            if self.error_at_table_m is None
            else round(1000 * self.error_at_table_m, 1),
            "point_errors_mm": None
            if self.point_errors_m is None
            else [round(1000 * e, 1) for e in self.point_errors_m],
            "points": len(self.points_in_base),
            "headings_used": self.headings_used,
            "points_in_base": self.points_in_base,
            "points_in_camera": self.points_in_camera,
        }


def _table_under(camera_pose: FloatArray) -> FloatArray:
    """Where the camera's optical axis meets the table (z = 0 of the base frame)."""
    origin, axis = camera_pose[:3, 3], camera_pose[:3, 2]
    if axis[2] > -1e-3:
        raise CalibrationError("the workspace camera does not look down at the table")
    hit: FloatArray = origin + axis * (-origin[2] / axis[2])
    return hit


def calibration_points(camera_pose: FloatArray, count: int = 3) -> list[FloatArray]:
    """Points over the table well inside the camera's view (placed from the pose the driver
    reports, which the fit does not use): the paper's three, a triangle around the point under the
    optical axis, then up to three more for a least-squares fit. None is straight out from the base
    under the camera: there the arm hides the spoon from it in every heading."""
    if not 3 <= count <= MAX_CALIBRATION_POINTS:
        raise CalibrationError(f"the calibration takes 3 to {MAX_CALIBRATION_POINTS} points, got {count}")
    centre = _table_under(np.asarray(camera_pose, dtype=float))
    d = CALIBRATION_SPREAD_M
    corners = (
        *((d, 0.6 * d), (-d, 0.6 * d), (-d, -0.4 * d)),  # the paper's three
        *((1.3 * d, 0.0), (d, -0.4 * d), (-d, 0.1 * d)),
    )
    return [np.array([centre[0] + dx, centre[1] + dy, CALIBRATION_HEIGHT_M]) for dx, dy in corners[:count]]


def evaluate_calibration(
    seen: list[FloatArray],
    known: list[FloatArray],
    true_pose: FloatArray | None,
    headings: list[int] | None = None,
) -> WorkspaceCalibration:
    """The fit (three points: the paper's; more: least squares) and, given the sim's true camera
    pose, its errors (evaluation only: nothing in the daemon decides on them)."""
    camera, base = np.array(seen), np.array(known)
    fit = three_point_calibration(camera, base) if len(seen) == 3 else fit_rigid_transform(camera, base)
    rotation = translation = at_table = None
    point_errors = None
    if true_pose is not None:
        error = pose_error(fit.base_from_camera, true_pose)
        rotation, translation = error.rotation_deg, error.translation_m
        centre = _table_under(np.asarray(true_pose, dtype=float))
        in_camera = base_to_camera(centre, true_pose)
        at_table = float(np.linalg.norm(camera_to_base(in_camera, fit.base_from_camera) - centre))
        point_errors = [
            float(np.linalg.norm(camera_to_base(c, true_pose) - b)) for c, b in zip(seen, known, strict=True)
        ]
    return WorkspaceCalibration(
        base_from_camera=fit.base_from_camera,
        points_in_base=[_rounded(p) or [] for p in known],
        points_in_camera=[_rounded(p) or [] for p in seen],
        residual_rms_m=fit.rms,
        rotation_error_deg=rotation,
        translation_error_m=translation,
        error_at_table_m=at_table,
        point_errors_m=point_errors,
        headings_used=list(headings or []),
    )


async def calibrate_workspace_camera(
    runtime: Runtime, *, apply: bool = False, points: int = 3
) -> dict[str, Any]:
    """The dashboard's "calibrate the workspace camera": runs the give flow's three-point calibration
    (``points`` up to 6 for a least-squares fit; the arm moves, only from idle with no object in the
    hand, and takes the spoon) and returns the fit and, in the sim, its error against the camera pose
    the sim renders from (evaluation only). ``apply`` makes the object table use the fit from then on
    instead of the driver's pose. CommandRefused when the robot is busy, FeeddError ``not_available``
    without a workspace camera, ``bad_input`` for a point count out of range; a measurement that
    failed answers ``ok: false`` with the reason (the arm is home again)."""
    if isinstance(points, bool) or not isinstance(points, int) or not 3 <= points <= MAX_CALIBRATION_POINTS:
        raise FeeddError(f"points: 3 to {MAX_CALIBRATION_POINTS}, got {points!r}", code="bad_input")
    flow = next((f for f in runtime.flows if isinstance(f, GiveFlow)), None)
    if flow is None or "workspace" not in runtime.driver.cameras:
        raise FeeddError("this robot has no workspace camera to calibrate", code="not_available")
    if runtime.state is not Core.IDLE or flow.run is not None or flow._holding_object():
        raise CommandRefused("the camera is calibrated from idle, with nothing in the hand")
    future: asyncio.Future[WorkspaceCalibration] = asyncio.get_running_loop().create_future()
    flow._calibration = future
    flow._calibration_points = points
    if not await runtime.supervisor.fire("calibrate_camera"):
        flow._calibration = None
        raise CommandRefused("the robot could not start the calibration")
    try:
        result = await future
    except (CalibrationError, ValueError) as err:
        return {"ok": False, "code": "calibration_failed", "reason": str(err)}
    except Exception as err:
        return {"ok": False, "code": "interrupted", "reason": str(err) or type(err).__name__}
    if apply:
        runtime.perception.workspace_pose = result.base_from_camera
    return {"ok": True, "applied": apply, **result.as_dict()}


FLOW = GiveFlow
