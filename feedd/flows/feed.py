"""The feed flow (the feeding paper): calibrate the spoon camera, scoop, check the scoop (re-scoop when
it is short), bring the spoon to the face and the mouth while tracking it, wait for the bite, retreat.

It declares its states, commands and transitions for the runtime (feedd/runtime/) and runs one step
per state through its ``FlowContext``. Its results are typed: a ``Scoop`` per spoon check, a ``Bite``
per delivered (or abandoned) bite.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, ClassVar

import numpy as np

from feedd.commands import Command, CommandKind, CommandSource
from feedd.config import Autonomy, BowlPoses, MealSettings, PortionControl, PosesConfig, SpoonTilt
from feedd.drivers.protocol import Arm, FloatArray, Frame, GroundTruth, ToolName
from feedd.errors import BadInput, SafetyFault
from feedd.events import EventKind
from feedd.flows.tools import holding, take_spoon
from feedd.motion.delivery import DeliveryGeometry, pose_in_front, tilt_goal, tracking_goal
from feedd.motion.limits import SpeedProfile
from feedd.motion.motion import GoalProvider, MotionResult, MotionStep, fixed_goal
from feedd.motion.rotations import angle_between, matrix_to_quat, quat_to_matrix
from feedd.motion.scoop import (
    ScoopDemo,
    ScoopPointPolicy,
    ScoopReplay,
    StoppableScoopGoal,
    choose_scoop_point,
    collection_window,
    constant_speed_demo,
    level_drag_demo,
    lift_after_stop,
    load_scoop_demo,
)
from feedd.runtime.context import Flow, FlowContext, FlowResult, Outcome, Step
from feedd.runtime.machine import Core, StateSpec, Transition, transition
from feedd.scene.resolve import food_refusal, food_words
from feedd.store.records import ResumableMeal
from feedd.vision.mouth import MouthEstimate
from feedd.vision.portion import (
    Cylinder,
    EmptySpoonCloud,
    ModeChoice,
    PortionEstimator,
    PortionMode,
    PortionParams,
    SpoonHeadMask,
    choose_mode,
    cylinder_in_camera,
    empty_spoon_cloud,
    food_is_heaped,
    spoon_head_mask,
)
from feedd.vision.portion.control import PortionWatch, surface_heights_near
from feedd.vision.portion.stored import FoodPortion, load_food_portion
from feedd.vision.spoon import (
    SpoonCalibration,
    SpoonCalibrationParams,
    SpoonCheck,
    SpoonCheckParams,
    calibrate_spoon,
    check_spoon,
)

log = logging.getLogger(__name__)

# The first motion from an unknown pose: near the face it crawls (a person may be right there).
RECOVERY_NEAR_MPS = 0.03
TILT_RATE_DPS = 8.0  # the spoon tilts this slowly at the mouth, degrees per second


class FeedState(StrEnum):
    CALIBRATING = "calibrating"
    ACQUIRING = "acquiring"
    VERIFYING = "verifying"
    TO_STANDOFF = "to_standoff"
    APPROACHING = "approaching"
    WAITING_BITE = "waiting_bite"
    TILTING_SPOON = "tilting_spoon"
    RETREATING = "retreating"


S = FeedState
_BACK = S.RETREATING  # cancel from any feed state: the spoon goes back first

STATES: tuple[StateSpec, ...] = (
    StateSpec(S.CALIBRATING, "checking the empty spoon", moving=True, cancel_to=_BACK),
    StateSpec(S.ACQUIRING, "scooping food", moving=True, gated=True, cancel_to=_BACK),
    StateSpec(S.VERIFYING, "looking at the spoon", busy=True, cancel_to=_BACK),
    StateSpec(
        S.TO_STANDOFF, "bringing the spoon in front of the face", moving=True, gated=True, cancel_to=_BACK
    ),
    StateSpec(S.APPROACHING, "bringing the spoon to the mouth", moving=True, gated=True, cancel_to=_BACK),
    StateSpec(
        S.WAITING_BITE,
        "waiting for the bite",
        cancel_to=_BACK,
        waits_for="the bite (or go to take the spoon back)",
    ),
    StateSpec(S.TILTING_SPOON, "tilting the spoon at the mouth", moving=True, cancel_to=_BACK),
    # the retreat always finishes: cancel is refused there
    StateSpec(S.RETREATING, "moving the spoon back", moving=True, gated=True),
)

REFUSALS: dict[tuple[CommandKind, str], str] = {
    (CommandKind.START_MEAL, Core.IDLE): "a meal is already open: say go for the next bite, or end the meal",
    (CommandKind.GO, Core.IDLE): "no meal is open: start a meal first",
    (CommandKind.END_MEAL, Core.IDLE): "no meal is open",
    (
        CommandKind.RESUME_MEAL,
        Core.IDLE,
    ): "there is no interrupted meal to resume (or a meal is open already)",
    (CommandKind.RESCOOP, Core.AWAITING_GO): "the spoon has not been checked yet; go scoops",
    (CommandKind.CANCEL, S.RETREATING): "already moving back; the retreat always finishes",
}


# ---------------------------------------------------------------------- typed results


@dataclass(frozen=True)
class Scoop(FlowResult):
    """One scoop and its spoon check."""

    event_kind: ClassVar[EventKind] = EventKind.SCOOP
    meal_id: str
    bite_index: int
    attempt: int
    scoop_point: list[float]
    correlation: float
    estimated_grams: float
    enough: bool
    path_length_m: float
    truth: dict[str, Any] = field(default_factory=dict)
    food: str = ""  # what the bowl holds, and which bowl the scoop came from
    bowl: str = ""
    # Portion control (empty / None when it is off): the mode asked for and the estimator that ran,
    # the target, whether the estimate stopped the scoop, and any fallback said in words.
    portion: str = ""
    portion_mode: str = ""
    target_grams: float | None = None
    portion_stopped: bool | None = None
    portion_note: str = ""


@dataclass(frozen=True)
class Bite(FlowResult):
    """One bite: taken, timed out, skipped, cancelled, or no food scooped."""

    event_kind: ClassVar[EventKind] = EventKind.BITE
    meal_id: str
    bite_index: int
    result: str
    estimated_grams: float | None
    rescoops: int
    mouth_estimate: list[float] | None
    path_length_m: float
    duration_s: float
    truth: dict[str, Any] = field(default_factory=dict)
    food: str = ""  # what the bowl holds, and which bowl the bite came from
    bowl: str = ""
    portion: str = ""  # as on Scoop: portion control's mode, estimator, target and fallback
    portion_mode: str = ""
    target_grams: float | None = None
    portion_stopped: bool | None = None
    portion_note: str = ""
    # The largest contact force on the person during the bite, N (for a cancelled bite, up to the
    # moment its retreat began); None where the driver cannot tell.
    max_contact_n: float | None = None


# ---------------------------------------------------------------------- ground truth (evaluation)


class TruthProbe:
    """Ground truth for the meal log and the evaluation, from a simulator's GroundTruth.

    The flow puts these fields on its results (true grams, the spoon's distance from the true mouth)
    but never reads them to decide anything: a real robot has no such probe."""

    def __init__(self, truth: GroundTruth, arm: Arm) -> None:
        self.truth = truth
        self.arm = arm
        self._eaten_at_bite_start = truth.grams_eaten()

    def _spoon_to_mouth(self) -> float:
        tool = self.arm.kinematics.tool_pose(self.arm.joint_state().positions)[:3, 3]
        return float(np.linalg.norm(tool - self.truth.mouth_position()))

    def bite_started(self) -> None:
        self._eaten_at_bite_start = self.truth.grams_eaten()

    def scoop_fields(self) -> dict[str, Any]:
        return {"true_grams": round(self.truth.grams_on_spoon(), 3)}

    def at_mouth_fields(self, mouth_estimate: FloatArray | None) -> dict[str, Any]:
        """At the spoon's arrival at the mouth, where the bite happens: its distance from the true mouth
        (which includes the distance-to-mouth setting) and the mouth estimate's own error."""
        fields: dict[str, Any] = {"mouth_error_m": round(self._spoon_to_mouth(), 4)}
        if mouth_estimate is not None:
            error = float(np.linalg.norm(np.asarray(mouth_estimate) - self.truth.mouth_position()))
            fields["estimate_error_m"] = round(error, 4)
        return fields

    def bite_fields(self) -> dict[str, Any]:
        """When the spoon check saw the bite: the true grams eaten, and how far the mouth then was (the
        person may have moved away after biting)."""
        eaten = self.truth.grams_eaten() - self._eaten_at_bite_start
        return {"true_grams": round(eaten, 3), "spoon_to_mouth_after_m": round(self._spoon_to_mouth(), 4)}


# ---------------------------------------------------------------------- the bowls

FEEDING_BOWL = "feeding bowl"


@dataclass(frozen=True, eq=False)
class Bowl:
    """A bowl the spoon scoops from, with its taught poses: the feeding bowl (poses.bowl_scoop_center,
    poses.above_bowl), or another one of poses.bowls, whose scoop is the demo turned to its heading."""

    name: str
    food: str
    scoop_centre: FloatArray
    rectangle: tuple[float, float]
    rectangle_yaw: float
    food_depth: float
    above: tuple[FloatArray, FloatArray]  # position, quaternion
    turn: FloatArray | None = None  # rotation of the demo (base frame); None: as recorded
    spoon_threshold: float | None = None  # enough food for this food; None: the meal's setting
    grams_line: tuple[float, float] | None = None  # its correlation -> grams; None: vision.spoon's

    @classmethod
    def feeding(cls, poses: PosesConfig, food: str) -> Bowl:
        return cls(
            FEEDING_BOWL,
            food,
            np.asarray(poses.bowl_scoop_center, dtype=float),
            poses.scoop_rectangle_m,
            poses.scoop_rectangle_yaw_rad,
            poses.food_depth_m,
            (np.asarray(poses.above_bowl, dtype=float), np.asarray(poses.above_bowl_quaternion, dtype=float)),
        )

    @classmethod
    def taught(cls, poses: PosesConfig, bowl: BowlPoses) -> Bowl:
        # The demo was recorded at the feeding bowl's heading (above_bowl_quaternion): turned by the
        # rotation from that heading to this bowl's, it scoops along this bowl's heading.
        turn = quat_to_matrix(bowl.above_quaternion) @ quat_to_matrix(poses.above_bowl_quaternion).T
        heading = quat_to_matrix(bowl.above_quaternion)[:, 0]
        return cls(
            bowl.name,
            bowl.food,
            np.asarray(bowl.scoop_center, dtype=float),
            bowl.scoop_rectangle_m,
            math.atan2(float(heading[1]), float(heading[0])),
            bowl.food_depth_m,
            (np.asarray(bowl.above, dtype=float), np.asarray(bowl.above_quaternion, dtype=float)),
            turn,
            bowl.spoon_threshold,
            bowl.grams_line,
        )

    def demo(self, demo: ScoopDemo) -> ScoopDemo:
        """The demonstrated scoop for this bowl: as recorded, or turned to its heading."""
        if self.turn is None:
            return demo
        quaternions = np.array([matrix_to_quat(self.turn @ quat_to_matrix(q)) for q in demo.quaternions])
        for i in range(1, len(quaternions)):  # keep them sign-continuous for the interpolation
            if float(quaternions[i] @ quaternions[i - 1]) < 0.0:
                quaternions[i] = -quaternions[i]
        return ScoopDemo(demo.times, demo.positions @ self.turn.T, quaternions, demo.rate_hz, demo.frame)


def bowl_for(food: str, bowls: tuple[Bowl, ...]) -> Bowl | None:
    """The bowl that holds ``food`` as a person names it ("peas", "the green peas", "bowl of peas")."""
    said = food_words(food)
    for bowl in bowls:
        if said & (food_words(bowl.food) | food_words(bowl.name)) - {"bowl"}:
            return bowl
    return None


# ---------------------------------------------------------------------- the flow


@dataclass
class MealRun:
    meal_id: str
    food: str
    started: float
    bite_index: int = 0  # the bite in progress (1-based) or the last one
    bites_taken: int = 0
    attempt: int = 0  # scoops for the current bite
    bite_started: float = 0.0
    bite_path_m: float = 0.0
    meal_path_m: float = 0.0
    last_check: SpoonCheck | None = None
    spoon_checked: bool = False
    bite_result: str = ""
    grams: list[float] = field(default_factory=list)
    portion: PortionScoop | None = None  # the bite's last portion-controlled scoop


@dataclass
class PortionScoop:
    """What portion control did on one scoop, for the Scoop and Bite results."""

    requested: str  # the setting: 2d, 3d or auto
    target_grams: float
    choice: ModeChoice
    mode_used: str = ""
    stopped: bool = False
    estimated_grams: float | None = None
    note: str = ""
    stop_latency_s: float | None = None  # from the frame that reached the target to the stop

    def fields(self) -> dict[str, Any]:
        return {
            "portion": self.requested,
            "portion_mode": self.mode_used or self.choice.mode.value,
            "target_grams": round(self.target_grams, 2),
            "portion_stopped": self.stopped,
            "portion_note": self.note,
        }


def _rounded(v: FloatArray) -> list[float]:
    return [round(float(x), 4) for x in v]


class FeedFlow(Flow):
    name = "feed"
    states = STATES
    commands = frozenset(
        {
            CommandKind.START_MEAL,
            CommandKind.RESUME_MEAL,
            CommandKind.SKIP,
            CommandKind.RESCOOP,
            CommandKind.END_MEAL,
        }
    )
    hold_cancel_to = S.RETREATING
    refusals = REFUSALS
    options = frozenset({"probe", "scoop_demo", "resumable", "portions"})

    def __init__(
        self,
        ctx: FlowContext,
        *,
        probe: TruthProbe | None = None,
        scoop_demo: ScoopDemo | None = None,
        resumable: ResumableMeal | None = None,
        portions: Mapping[str, FoodPortion] | None = None,
    ) -> None:
        super().__init__(ctx)
        # f2D / f3D per food: given (tests), else feedd/data/portion_<food>.json.
        self._portions: dict[str, FoodPortion | None] = dict(portions or {})
        # The spoon's static head mask and pcd_init, from the empty spoon at the calibration.
        self.portion_spoon: tuple[SpoonHeadMask, EmptySpoonCloud | None, str] | None = None
        # ... and over each bowl, from the first scoop of a bite (the spoon empty): what the scoop uses.
        self._portion_spoon_over: dict[str, tuple[SpoonHeadMask, EmptySpoonCloud | None, str]] = {}
        self.probe = probe
        self.scoop_demo = scoop_demo or load_scoop_demo()
        self.resumable = resumable  # the meal a crash interrupted, offered by resume_meal
        self.rng = np.random.default_rng(ctx.config.driver.seed)
        self.spoon_cal: SpoonCalibration | None = None
        self.meal: MealRun | None = None
        # How far each bowl's food surface has sunk below its taught scoop centre (by bowl name).
        self.food_sunk_m: dict[str, float] = {}
        self.bowl: Bowl | None = None  # the bowl the meal scoops from; None: the feeding bowl
        self._asked_bowl: Bowl | None = None  # named by the command being taken ("feed me the peas")
        self._bite_bowl: Bowl | None = None  # the bowl of the bite in progress (its re-scoops too)
        self._demos: dict[str, ScoopDemo] = {}
        self._new_bite = True
        self._bite_after_calibration = False
        self._scoop_point: FloatArray = np.zeros(3)
        self._ending_meal = False
        self._meal_food: str | None = None
        # A go that came while the spoon calibration after Start meal ran: taken when it ends.
        self._calibrating_for_start = False
        self.pending_go = False
        # The spoon tilt at the mouth: once per bite; the wait for the bite goes on after it.
        self.tilted = False
        self._bite_deadline: float | None = None
        self._tilt_from: FloatArray = np.eye(4)
        self._arrived: tuple[FloatArray | None, dict[str, Any]] = (None, {})

    # ------------------------------------------------------------------ declarations

    def transitions(self) -> list[Transition]:
        meal_open = lambda: self.meal is not None  # noqa: E731
        return [
            transition("start_meal", Core.IDLE, S.CALIBRATING, lambda: self.meal is None),
            transition(
                "resume_meal",
                Core.IDLE,
                S.CALIBRATING,
                lambda: self.meal is None and self.resumable is not None,
            ),
            transition("go", Core.IDLE, S.RETREATING, lambda: self.meal is not None and self.ctx.displaced),
            transition(
                "go", Core.IDLE, S.CALIBRATING, lambda: self.meal is not None and self.spoon_cal is None
            ),
            transition("go", Core.IDLE, S.ACQUIRING, meal_open),
            # spoon_tilt = on_go: the first go at the mouth tilts the spoon, the next takes it back
            transition("go", S.WAITING_BITE, S.TILTING_SPOON, self._tilt_on_go),
            transition("go", S.WAITING_BITE, S.RETREATING),
            transition("skip", [Core.AWAITING_GO, S.WAITING_BITE], S.RETREATING),
            transition(
                "rescoop",
                Core.AWAITING_GO,
                S.ACQUIRING,
                lambda: self.meal is not None and self.meal.spoon_checked,
            ),
            transition("end_meal", Core.IDLE, None, meal_open),
            transition("end_meal", [Core.AWAITING_GO, S.WAITING_BITE], S.RETREATING),
            # the flow's own triggers, fired when a step finishes
            transition("calibrated", S.CALIBRATING, Core.IDLE),
            transition("calibrated_go", S.CALIBRATING, S.ACQUIRING),  # a go found the spoon uncalibrated
            transition("scooped", S.ACQUIRING, S.VERIFYING),
            transition("scoop_ok", S.VERIFYING, S.TO_STANDOFF),
            transition("scoop_short", S.VERIFYING, S.ACQUIRING),
            transition("no_food", S.VERIFYING, S.RETREATING),
            transition("at_standoff", S.TO_STANDOFF, S.APPROACHING),
            transition("at_mouth", S.APPROACHING, S.WAITING_BITE),
            transition("bite_done", S.WAITING_BITE, S.RETREATING),
            transition("tilt", S.WAITING_BITE, S.TILTING_SPOON),
            transition("tilted", S.TILTING_SPOON, S.WAITING_BITE),
            transition("face_lost", [S.TO_STANDOFF, S.APPROACHING], S.RETREATING),
            transition("retreated", S.RETREATING, Core.IDLE),
        ]

    def step(self, state: StrEnum) -> Step | None:
        steps: dict[StrEnum, Step] = {
            S.CALIBRATING: self._calibrate,
            S.ACQUIRING: self._acquire,
            S.VERIFYING: self._verify,
            S.TO_STANDOFF: self._to_standoff,
            S.APPROACHING: self._approach,
            S.WAITING_BITE: self._wait_bite,
            S.TILTING_SPOON: self._tilt,
            S.RETREATING: self._retreat,
        }
        return steps.get(state)

    @property
    def config_food(self) -> str:
        return self.ctx.driver_info.food or "rice"

    def feeding_bowl(self) -> Bowl:
        return Bowl.feeding(self.ctx.config.poses, self.config_food)

    def other_bowls(self) -> tuple[Bowl, ...]:
        poses = self.ctx.config.poses
        return tuple(Bowl.taught(poses, bowl) for bowl in poses.bowls)

    def bowl_for_food(self, food: str) -> Bowl | None:
        """The taught bowl that holds ``food`` (the feeding bowl first), or None."""
        feeding = self.feeding_bowl()
        return bowl_for(food, (feeding, *self.other_bowls()))

    def prepare(self, command: Command) -> CommandKind | Outcome | None:
        kind = command.kind
        self._asked_bowl = None
        if command.source is CommandSource.MOUTH:
            return self._mouth_go(kind)
        if kind in (CommandKind.MORE, CommandKind.LESS):
            if self.ctx.state not in {*(spec.state for spec in STATES), *Core}:
                return None  # another flow's state (the drink's "less" tilts the cup back): its command
            return self._bite_size(kind)
        if kind is CommandKind.FEED:
            food = command.args.get("food")
            if food is not None:
                asked = self.bowl_for_food(str(food))
                if asked is None:
                    others = [bowl.food for bowl in self.other_bowls()]
                    return False, food_refusal(str(food), self.config_food, others), "not_available"
                self._asked_bowl = asked
            kind = CommandKind.START_MEAL if self.meal is None else CommandKind.GO
        if kind is CommandKind.GO and self._calibrating_for_start and self.ctx.state is S.CALIBRATING:
            self.pending_go = True
            if self._asked_bowl is not None:
                self.bowl = self._asked_bowl
            self.ctx.publish_state(S.CALIBRATING, "pending_go")
            return True, "", "ok"
        if kind is CommandKind.START_MEAL:
            food = command.args.get("food")
            if self._asked_bowl is None and food is not None:
                # start_meal {"food": "peas"} scoops from the bowl of peas; any other food is the meal's
                # label on the feeding bowl, as it always was.
                self._asked_bowl = bowl_for(str(food), self.other_bowls())
            self._meal_food = (
                self._asked_bowl.food if self._asked_bowl is not None else str(food or self.config_food)
            )
        asked = command.args.get("meal_id")
        if kind is CommandKind.RESUME_MEAL and asked not in (None, self._resumable_id()):
            return False, f"meal {asked!r} is not the interrupted meal", "not_available"
        return kind if kind is not command.kind else None

    def _bite_size(self, kind: CommandKind) -> Outcome:
        if self.ctx.busy:
            return False, "the bite size changes between scoops, not during one", "robot_moving"
        if self.ctx.settings.portion is not PortionControl.OFF:
            # Portion control scoops to grams: more / less is half a gram, inside what the spoon holds.
            grams = self.ctx.settings.bite_grams + (0.5 if kind is CommandKind.MORE else -0.5)
            try:
                self.ctx.update_settings({"bite_grams": round(grams, 2)})
            except BadInput as exc:
                return False, exc.message, exc.code
            return True, "", "ok"
        # Lower correlation = more food: 0.02 is about 1 g on the fitted regression.
        delta = -0.02 if kind is CommandKind.MORE else 0.02
        threshold = float(np.clip(self.ctx.settings.spoon_threshold + delta, 0.05, 0.95))
        self.ctx.update_settings({"spoon_threshold": round(threshold, 3)})
        return True, "", "ok"

    def entered(self, before: StrEnum, after: StrEnum, trigger: str) -> None:
        if trigger == "start_meal":
            self._open_meal()
            self.bowl = self._asked_bowl  # None: the feeding bowl
        elif trigger == "resume_meal":
            food = self.resumable.food if self.resumable is not None else None
            self._open_meal(resume=self.resumable)
            self.bowl = bowl_for(food, self.other_bowls()) if food else None
        elif trigger == "go" and self._asked_bowl is not None:
            self.bowl = self._asked_bowl  # "feed me the peas" in an open meal: the next bite is peas
        self._asked_bowl = None
        if trigger == "at_mouth":
            self.tilted, self._bite_deadline = False, None
        self._bite_after_calibration = trigger == "go" and after is S.CALIBRATING
        self._calibrating_for_start = trigger in ("start_meal", "resume_meal") and after is S.CALIBRATING
        if after is not S.CALIBRATING:
            self.pending_go = False  # cancel, pause, e-stop or the step's end: a held go is taken or void
        if trigger == "end_meal" and after is Core.IDLE:
            self._end_meal_record("ended")
        if trigger in ("cancel", "skip", "end_meal") and self.meal is not None:
            self.meal.bite_result = {"cancel": "cancelled", "skip": "skipped", "end_meal": "cancelled"}[
                trigger
            ]
            # Cancelling the start (nothing served yet) cancels the meal, like ending it.
            self._ending_meal = trigger == "end_meal" or (trigger == "cancel" and before is S.CALIBRATING)

    def auto_continues(self, state: StrEnum, trigger: str) -> bool:
        return (
            state is Core.IDLE
            and self.meal is not None
            and trigger in ("calibrated", "retreated")
            and self.meal.bite_result not in ("cancelled", "no_food")
        )

    def waiting_for(self, state: StrEnum) -> str | None:
        if state is S.WAITING_BITE and self._tilt_on_go():
            return "the bite (or go to tilt the spoon)"
        if state is not Core.IDLE:
            return None
        if self.meal is None:
            offer = "start a meal, or resume the interrupted one" if self.resumable else "start a meal"
            notice = self.ctx.displaced_notice
            return f"{offer} ({notice})" if notice else offer
        if self.ctx.settings.autonomy is Autonomy.AUTO and self.ctx.auto_continue_pending:
            return "nothing: the next bite starts by itself"
        return "go for the next bite"

    def run_id(self) -> str | None:
        return self.meal.meal_id if self.meal else None

    def status_fields(self) -> dict[str, Any]:
        meal = self.meal
        return {
            "pending_go": self.pending_go,
            "resumable_meal": None
            if self.resumable is None or meal is not None
            else {
                "meal_id": self.resumable.meal_id,
                "food": self.resumable.food,
                "bites_taken": self.resumable.bites_taken,
                "started": self.resumable.started,
            },
            "meal": None
            if meal is None
            else {
                "meal_id": meal.meal_id,
                "food": meal.food,
                "bite_index": meal.bite_index,
                "bites_taken": meal.bites_taken,
                "attempt": meal.attempt,
                "path_length_m": round(meal.meal_path_m, 3),
            },
        }

    def shutdown(self) -> None:
        if self.meal is not None:
            self._end_meal_record("shutdown")

    # ------------------------------------------------------------------ motions

    async def _move(self, name: str, goal: GoalProvider, **kwargs: Any) -> MotionStep:
        """One motion, its path counted on the bite and the meal; kwargs go to ``ctx.motion``."""
        step = await self.ctx.move(self.ctx.motion(name, goal, **kwargs))
        if self.meal is not None:
            self.meal.bite_path_m += step.path_length
            self.meal.meal_path_m += step.path_length
        return step

    async def _go_checked(self, name: str, goal: GoalProvider, **kwargs: Any) -> MotionStep:
        """A motion that must reach its goal (else a SafetyFault)."""
        step = await self._move(name, goal, **kwargs)
        if step.result is not MotionResult.REACHED:
            result = step.result.value if step.result else "no result"
            raise SafetyFault(f"{name}: {result} {step.detail}".strip())
        return step

    def _recovery_speed(self) -> SpeedProfile:
        s = self.ctx.settings
        near = min(s.speed_near_mps, RECOVERY_NEAR_MPS)
        return SpeedProfile(far_speed=near, near_speed=near, far_distance=s.near_face_m)

    def _geometry(self) -> DeliveryGeometry:
        s = self.ctx.settings
        return DeliveryGeometry(stand_off=s.stand_off_m, distance_to_mouth=s.distance_to_mouth_m)

    # ------------------------------------------------------------------ perception

    def _spoon_threshold(self) -> float:
        """The meal's enough-food threshold, or the bite's bowl's own one moved as more/less moved the
        meal's (the fitted line is rice's and peanuts': a spoon of peas never weighs rice's 4 g)."""
        threshold = self.ctx.settings.spoon_threshold
        bowl = self._bite_bowl
        if bowl is None or bowl.spoon_threshold is None:
            return threshold
        moved = threshold - self.ctx.config.meal.spoon_threshold
        return float(np.clip(bowl.spoon_threshold + moved, 0.05, 0.999))

    def _spoon_params(self) -> SpoonCheckParams:
        s = self.ctx.config.vision.spoon
        bowl = self._bite_bowl
        intercept, slope = (
            bowl.grams_line if bowl is not None and bowl.grams_line else (s.grams_intercept, s.grams_slope)
        )
        return SpoonCheckParams(
            threshold=self._spoon_threshold(),
            grams_intercept=intercept,
            grams_slope=slope,
            empty_logit_intercept=s.empty_logit_intercept,
            empty_logit_slope=s.empty_logit_slope,
        )

    async def _spoon_check(self) -> SpoonCheck:
        if self.spoon_cal is None:
            raise SafetyFault("the spoon camera is not calibrated")
        start = self.ctx.now()
        checks = []
        for _ in range(self.ctx.config.vision.spoon.check_frames):
            frame = await self.ctx.fresh_frame("spoon", start)
            start = frame.stamp
            checks.append(
                await self.ctx.off_loop(check_spoon, self.spoon_cal, frame.rgb, self._spoon_params())
            )
        # the median frame by correlation: one noisy frame does not decide a re-scoop
        checks.sort(key=lambda c: c.correlation)
        check = checks[len(checks) // 2]
        self.ctx.publish(
            EventKind.PERCEPTION,
            sensor="spoon",
            correlation=round(check.correlation, 4),
            enough=check.enough_food,
            empty=check.empty,
            estimated_grams=round(check.estimated_grams, 2),
            fill_ratio=round(check.fill_ratio, 3),
        )
        return check

    # ------------------------------------------------------------------ the steps

    async def _back_off_home(self) -> None:
        """From wherever the arm is (a restart, a reset): slowly away from the face first, along the
        approach line to the stand-off, then home; both on planner-checked paths."""
        ctx = self.ctx
        q = ctx.joint_positions()
        tool = ctx.kin.tool_pose(q)[:3, 3]
        face = ctx.face_point(ctx.now())
        near_face = face is not None and float(np.linalg.norm(tool - face)) < ctx.settings.stand_off_m
        if near_face and face is not None:
            back = pose_in_front(face, ctx.settings.stand_off_m, self._geometry())
            # Hold the posture while crawling out: the null-space pull toward home from a far-off
            # posture made the spoon drift at twice its speed limit (measured in the sim).
            speed = self._recovery_speed()
            await self._go_checked("back_off", fixed_goal(*back), speed=speed, posture=q)
            await self._go_checked("home", ctx.home_goal())
        else:
            await self._go_checked("home", ctx.home_goal(), speed=self._recovery_speed())
        ctx.arm_home()

    async def _calibrate(self) -> None:
        ctx = self.ctx
        if ctx.displaced:
            await self._back_off_home()
        if holding(ctx).holding is not ToolName.SPOON:  # another flow left it in its holder
            await take_spoon(ctx)
        poses = ctx.config.poses
        calibration = fixed_goal(poses.spoon_calibration, poses.spoon_calibration_quaternion)
        await self._go_checked("to_calibration", calibration)
        ctx.set_camera("spoon", ctx.config.vision.spoon_rate_hz)
        frame = await ctx.fresh_frame("spoon", ctx.now())
        params = SpoonCalibrationParams(hist_bins=ctx.config.vision.spoon.hist_bins)
        self.spoon_cal = await ctx.off_loop(calibrate_spoon, frame.rgb, params)
        # Only with portion control on: off, a meal does no more vision than before it existed.
        if ctx.settings.portion is not PortionControl.OFF:
            self.portion_spoon = await self._portion_spoon(frame)
        ctx.set_camera("spoon", 0.0)
        if self._bite_after_calibration:
            self._bite_after_calibration = False
            await ctx.next("calibrated_go", S.ACQUIRING)  # the person asked for a bite
            return
        if self.pending_go:
            # The go came during the check: it is the go an idle meal would wait for, so the bite
            # starts from here as it would from idle (scoop next), and the go is not asked for again.
            await ctx.fire("calibrated_go")
            return
        await self._go_checked("home", ctx.home_goal())
        if self.pending_go:  # the go came while the spoon went home: take it there, as idle would
            await ctx.fire("calibrated_go")
            return
        await ctx.fire("calibrated")

    async def _acquire(self) -> None:
        ctx = self.ctx
        meal = self._require_meal()
        if holding(ctx).holding is not ToolName.SPOON:
            await take_spoon(ctx)
        if self._new_bite:
            self._begin_bite(meal)
        meal.attempt += 1
        meal.spoon_checked = False
        bowl = self._bite_bowl or self.feeding_bowl()
        policy = ScoopPointPolicy(
            mode=ctx.settings.scoop_policy.value,
            size_x=bowl.rectangle[0],
            size_y=bowl.rectangle[1],
            yaw=bowl.rectangle_yaw,
        )
        # The food surface sinks as the meal goes on; follow it down (learnt from short scoops).
        surface = bowl.scoop_centre - np.array([0.0, 0.0, self.food_sunk_m.get(bowl.name, 0.0)])
        point = choose_scoop_point(surface, policy, self.rng)
        self._scoop_point = point
        above = fixed_goal(*bowl.above)
        meal.portion = await self._portion_plan(bowl, point)
        if meal.portion is not None:
            await self._portion_scoop(bowl, point, meal.portion)
            await ctx.fire("scooped")
            return
        replay = ScoopReplay(self._demo_for(bowl), point, ctx.settings.scoop_speed_factor)
        await self._go_checked("above_bowl", above)
        await self._go_checked("to_scoop", fixed_goal(*replay.start_pose()))
        await self._go_checked("scoop", replay.goal(), speed=replay.tracking_speed(ctx.speed_profile()))
        await self._go_checked("lift", above)
        await ctx.fire("scooped")

    # ------------------------------------------------------------------ portion control

    def food_portion(self, food: str) -> FoodPortion | None:
        """The fitted f2D / f3D of ``food`` (None: none fitted; the spoon check decides its scoops)."""
        if food not in self._portions:
            self._portions[food] = load_food_portion(food)
        return self._portions[food]

    def check_settings(self, settings: MealSettings) -> None:
        """With portion control on, refuse a bite size this spoon cannot hold of the meal's food."""
        if settings.portion is PortionControl.OFF:
            return
        bowl = self._bite_bowl or self.bowl or self.feeding_bowl()
        stored = self.food_portion(bowl.food)
        if stored is None:
            raise BadInput(
                f"no portion calibration for {bowl.food}: fit one with bench/fit_portion.py",
                code="no_portion_calibration",
            )
        stored.check_target(settings.bite_grams, _requested_mode(settings.portion))

    async def _portion_spoon(self, frame: Frame) -> tuple[SpoonHeadMask, EmptySpoonCloud | None, str] | None:
        """The static head mask (2D) and pcd_init (3D) of the empty spoon, from the calibration frame.

        The spoon camera rides on the hand: the cylinder of Eq. 6, given in the tool frame, is put in
        the camera's frame through the camera's pose and the tool's at this frame."""
        ctx = self.ctx
        try:
            head = await ctx.off_loop(spoon_head_mask, frame.rgb)
        except BadInput as exc:
            log.warning("portion control unavailable: %s", exc.message)
            return None
        if frame.depth is None:
            return head, None, "the spoon camera gives no depth: portion control runs in 2D"
        c = ctx.config.vision.portion
        camera_in_tool = np.linalg.inv(ctx.kin.tool_pose(ctx.joint_positions())) @ frame.camera_pose
        cylinder: Cylinder = cylinder_in_camera(
            c.cylinder_center_in_tool,
            (0.0, 0.0, 1.0),
            c.cylinder_radius_m,
            c.cylinder_height_m,
            camera_in_tool,
        )
        try:
            cloud = await ctx.off_loop(empty_spoon_cloud, frame.depth, frame.intrinsics, cylinder)
        except BadInput as exc:
            return head, None, f"no empty-spoon cloud ({exc.message}): portion control runs in 2D"
        return head, cloud, ""

    async def _portion_plan(self, bowl: Bowl, point: FloatArray) -> PortionScoop | None:
        """Portion control for this scoop, or None (off, or no calibration / head mask: said once)."""
        ctx = self.ctx
        setting = ctx.settings.portion
        if setting is PortionControl.OFF:
            return None
        stored = self.food_portion(bowl.food)
        why = ""
        if stored is None:
            why = f"no portion calibration for {bowl.food}"
        elif self.portion_spoon is None:
            why = "no spoon head mask from the calibration (portion control was off then, or no head seen)"
        if why:
            ctx.publish(
                EventKind.PERCEPTION, sensor="portion", action="off", reason=f"{why}: the spoon check decides"
            )
            return None
        assert stored is not None and self.portion_spoon is not None
        target = stored.check_target(ctx.settings.bite_grams, _requested_mode(setting))
        c = ctx.config.vision.portion
        speed = ctx.settings.portion_speed_mps
        if setting is PortionControl.AREA_2D:
            choice = ModeChoice(PortionMode.AREA_2D, "portion set to 2d")
        elif setting is PortionControl.VOLUME_3D:
            choice = ModeChoice(PortionMode.VOLUME_3D, "portion set to 3d")
        else:
            heaped, seen = await self._food_heaped(point)
            params = PortionParams(
                crossover_speed_mps=c.crossover_speed_mps, heaped_relief_m=c.heaped_relief_m
            )
            choice = choose_mode(speed, heaped, params)
            if not seen:
                choice = ModeChoice(
                    choice.mode, f"{choice.reason} (no scene depth of the bowl: heap not checked)"
                )
        return PortionScoop(setting.value, target, choice)

    async def _food_heaped(self, point: FloatArray) -> tuple[bool, bool]:
        """Whether the food round the scoop point is a heap, from the workspace camera's depth (the scene
        as seen from above the table); (False, False) when no camera shows the bowl."""
        ctx = self.ctx
        ctx.set_camera("workspace", 2.0)
        try:
            frame = await self._frame_within("workspace", ctx.now(), 2.0)
        except KeyError:  # this robot has no workspace camera
            return False, False
        finally:
            ctx.set_camera("workspace", 0.0)
        if frame is None or frame.depth is None:
            return False, False
        heights = await ctx.off_loop(
            surface_heights_near, frame.depth, frame.intrinsics, frame.camera_pose, point[:2], 0.03
        )
        if heights.size < 20:
            return False, False
        params = PortionParams(heaped_relief_m=ctx.config.vision.portion.heaped_relief_m)
        return food_is_heaped(heights, params), True

    async def _frame_within(self, camera: str, after: float, timeout_s: float) -> Frame | None:
        """The first frame after ``after``, or None when none came within ``timeout_s`` of clock time."""
        ctx = self.ctx
        fresh = asyncio.ensure_future(ctx.fresh_frame(camera, after))
        timer = asyncio.ensure_future(ctx.timers.sleep(timeout_s))
        try:
            await asyncio.wait({fresh, timer}, return_when=asyncio.FIRST_COMPLETED)
            return fresh.result() if fresh.done() else None
        finally:
            for task in (fresh, timer):
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task

    async def _portion_scoop(self, bowl: Bowl, point: FloatArray, plan: PortionScoop) -> None:
        """Eq. 3: the scoop at constant speed V while the estimator runs on each spoon frame; at the target
        the scoop's goal stops where it is (within the control tick the estimate came in), then the spoon
        lifts with its bowl turned up. A scoop that ends without reaching the target is short: the spoon
        check after it decides, and re-scoops (the fallback)."""
        ctx = self.ctx
        meal = self._require_meal()
        above = fixed_goal(*bowl.above)
        await self._go_checked("above_bowl", above)
        if meal.attempt == 1 or bowl.name not in self._portion_spoon_over:
            # The paper's pcd_init at p0: the empty spoon over this bowl, in the light the scoop is made
            # in (the head's shading over the light table differs, and f2D was fitted over the bowl).
            ctx.set_camera("spoon", ctx.config.vision.spoon_rate_hz)
            frame = await ctx.fresh_frame("spoon", ctx.now())
            ctx.set_camera("spoon", 0.0)
            found = await self._portion_spoon(frame)
            if found is not None:
                self._portion_spoon_over[bowl.name] = found
        head, cloud, depth_note = (
            self._portion_spoon_over.get(bowl.name) or self.portion_spoon or (None, None, "")
        )
        stored = self.food_portion(bowl.food)
        assert stored is not None and head is not None
        estimator = PortionEstimator(head, stored.area_grams, cloud, stored.volume_grams)
        demo = constant_speed_demo(level_drag_demo(self._demo_for(bowl)), ctx.settings.portion_speed_mps)
        start, end = collection_window(demo)
        watch = PortionWatch(estimator, plan.choice, plan.target_grams, armed_from_s=start, armed_until_s=end)
        replay = ScoopReplay(demo, point, 1.0)
        await self._go_checked("to_scoop", fixed_goal(*replay.start_pose()))
        goal = StoppableScoopGoal(replay)
        ctx.set_camera("spoon", ctx.config.vision.portion.rate_hz)
        watcher = asyncio.ensure_future(self._watch_portion(goal, watch, plan))
        try:
            await self._go_checked("scoop", goal, speed=replay.tracking_speed(ctx.speed_profile()))
        finally:
            watcher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await watcher
            ctx.set_camera("spoon", 0.0)
        plan.stopped = goal.stopped and goal.stop_reason == "target"
        plan.mode_used = watch.mode_used.value
        fallback = watch.fallback or (depth_note if plan.choice.mode is PortionMode.VOLUME_3D else "")
        plan.note = "; ".join(n for n in (fallback, plan.note) if n)
        if watch.last is not None:
            plan.estimated_grams = watch.last.grams
        if goal.stopped:
            turn, rise = lift_after_stop(ctx.tool_position(), demo)
            await self._go_checked("portion_hold", fixed_goal(*turn))
            await self._go_checked("portion_lift", fixed_goal(*rise))
        await self._go_checked("lift", above)

    async def _watch_portion(self, goal: StoppableScoopGoal, watch: PortionWatch, plan: PortionScoop) -> None:
        ctx = self.ctx
        max_age = ctx.config.vision.portion.max_frame_age_s
        after = ctx.now()
        said_fallback = False
        while not goal.finished(ctx.now()):
            frame = await self._frame_within("spoon", after, max_age)
            if frame is None:
                # No motion from a stale perception result: without frames the scoop stops where it is.
                goal.stop(ctx.now(), "stale")
                plan.note = f"no spoon frame for {max_age:.2f} s: the scoop stopped short"
                log.warning("portion control: %s", plan.note)
                ctx.publish(EventKind.PERCEPTION, sensor="portion", action="stale", reason=plan.note)
                return
            after = frame.stamp
            estimate = await ctx.off_loop(watch.estimate, frame.rgb, frame.depth)
            reached = watch.reached(estimate, frame.stamp, goal.schedule_time(frame.stamp))
            if watch.fallback and not said_fallback:
                said_fallback = True
                log.warning("portion control: %s", watch.fallback)
                ctx.publish(EventKind.PERCEPTION, sensor="portion", action="fallback", reason=watch.fallback)
            if reached:
                goal.stop(ctx.now(), "target")
                plan.stop_latency_s = ctx.now() - frame.stamp
                ctx.publish(
                    EventKind.PERCEPTION,
                    sensor="portion",
                    action="stop",
                    mode=estimate.mode.value,
                    reason=estimate.reason,
                    measure=round(estimate.measure, 3),
                    estimated_grams=round(estimate.grams, 2),
                    target_grams=round(plan.target_grams, 2),
                    frame_stamp=frame.stamp,
                    stop_latency_s=round(plan.stop_latency_s, 4),
                    frames=watch.frames,
                )
                return

    def _demo_for(self, bowl: Bowl) -> ScoopDemo:
        if bowl.name not in self._demos:
            self._demos[bowl.name] = bowl.demo(self.scoop_demo)
        return self._demos[bowl.name]

    def _begin_bite(self, meal: MealRun) -> None:
        self._bite_bowl = self.bowl or self.feeding_bowl()
        meal.bite_index += 1
        meal.attempt = 0
        meal.bite_started = self.ctx.now()
        meal.bite_path_m = 0.0
        meal.bite_result = ""
        meal.last_check = None
        meal.portion = None
        self._new_bite = False
        self.ctx.reset_contact_peak()
        if self.probe is not None:
            self.probe.bite_started()

    async def _verify(self) -> None:
        ctx = self.ctx
        meal = self._require_meal()
        ctx.set_camera("spoon", ctx.config.vision.spoon_rate_hz)
        check = await self._spoon_check()
        ctx.set_camera("spoon", 0.0)
        meal.last_check = check
        meal.spoon_checked = True
        portion = meal.portion
        enough, grams = check.enough_food, check.estimated_grams
        if portion is not None and portion.stopped and portion.estimated_grams is not None:
            # The estimate reached the target while scooping: that is the bite (the paper's Eq. 2).
            enough, grams = True, portion.estimated_grams
        ctx.publish_result(
            Scoop(
                meal_id=meal.meal_id,
                bite_index=meal.bite_index,
                attempt=meal.attempt,
                scoop_point=_rounded(self._scoop_point),
                correlation=round(check.correlation, 4),
                estimated_grams=round(grams, 2),
                enough=enough,
                path_length_m=round(meal.bite_path_m, 4),
                truth=self.probe.scoop_fields() if self.probe else {},
                **self._result_fields(portion),
            )
        )
        if enough and not check.enough_food:
            await ctx.next("scoop_ok", S.TO_STANDOFF)
            return
        if not check.enough_food:
            bowl = self._bite_bowl or self.feeding_bowl()
            sunk = self.food_sunk_m.get(bowl.name, 0.0) + ctx.config.poses.scoop_deeper_m
            self.food_sunk_m[bowl.name] = min(sunk, bowl.food_depth)
        if check.enough_food:
            await ctx.next("scoop_ok", S.TO_STANDOFF)
        elif meal.attempt <= ctx.settings.max_rescoops:
            await ctx.next("scoop_short", S.ACQUIRING)
        elif not check.empty:
            await ctx.next("scoop_ok", S.TO_STANDOFF)  # out of re-scoops: a small bite beats none
        else:
            # Nothing on the spoon after every re-scoop: the bowl may be empty. Say so; do not deliver.
            ctx.report_fault(
                "no_food_scooped", f"no food on the spoon after {meal.attempt} scoops: is the bowl empty?"
            )
            meal.bite_result = "no_food"
            self._publish_bite(meal, "no_food", 0.0, None, self.probe.scoop_fields() if self.probe else {})
            self._new_bite = True
            await ctx.fire("no_food")

    def _mouth_goal(self, distance: float) -> GoalProvider:
        """Track the latest mouth estimate; None (hold) when it is stale. Before any face has been seen in
        this bite, the taught delivery point stands in for the mouth (Obi's taught pose)."""
        ctx = self.ctx
        geometry = self._geometry()
        fallback = ctx.fallback_mouth()
        never_seen = ctx.mouth_estimate()[0] is None
        max_age = ctx.config.safety.mouth_max_age_s

        def mouth(_now: float) -> FloatArray | None:
            est, age = ctx.mouth_estimate()
            if est is None:
                return fallback if never_seen else None
            return est.position if age <= max_age else None

        return tracking_goal(mouth, distance, geometry)

    async def _track(self, name: str, distance: float) -> MotionStep:
        ctx = self.ctx
        ctx.set_camera("scene", ctx.config.vision.scene_rate_hz)
        goal = self._mouth_goal(distance)
        step = await self._move(name, goal, lost_grace=ctx.config.safety.face_lost_retreat_s)
        if step.result is MotionResult.GOAL_LOST:
            ctx.report_fault("face_lost", "the face was not seen for too long")
        return step

    async def _to_standoff(self) -> None:
        step = await self._track("to_standoff", self.ctx.settings.stand_off_m)
        if step.result is MotionResult.REACHED:
            await self.ctx.next("at_standoff", S.APPROACHING)
        elif step.result is MotionResult.GOAL_LOST:
            await self.ctx.fire("face_lost")
        else:
            raise SafetyFault(f"to_standoff: {step.result}")

    async def _approach(self) -> None:
        step = await self._track("approach", self.ctx.settings.distance_to_mouth_m)
        if step.result is MotionResult.REACHED:
            await self.ctx.fire("at_mouth")
        elif step.result is MotionResult.GOAL_LOST:
            await self.ctx.fire("face_lost")
        else:
            raise SafetyFault(f"approach: {step.result}")

    def _mouth_go(self, kind: CommandKind) -> Outcome | None:
        """The mouth held open (feedd/inputs/mouth_open.py) is a go only while the spoon waits at the
        mouth, checked here, as the go is taken: the input saw the state a frame earlier. And only when
        the spoon tilts on go: with it level, that go would take the spoon away with the food."""
        if kind is not CommandKind.GO or self.ctx.state is not S.WAITING_BITE:
            return (
                False,
                "the mouth held open is a go only while the spoon waits at the mouth",
                "not_at_mouth",
            )
        if self.ctx.settings.spoon_tilt is not SpoonTilt.ON_GO:
            return (
                False,
                "the open mouth's go tilts the spoon in: set meal.spoon_tilt to on_go (level, that go would "
                "take the spoon away with the food)",
                "spoon_does_not_tilt",
            )
        return None

    def _tilt_on_go(self) -> bool:
        return self.ctx.settings.spoon_tilt is SpoonTilt.ON_GO and not self.tilted

    async def _wait_bite(self) -> None:
        ctx = self.ctx
        meal = self._require_meal()
        ctx.set_camera("spoon", ctx.config.vision.spoon_rate_hz)
        if self._bite_deadline is None:  # just arrived (not back from the tilt)
            self._bite_deadline = ctx.now() + ctx.settings.bite_timeout_s
            arrived_with, _ = ctx.mouth_estimate()
            arrival = None if arrived_with is None else arrived_with.position
            self._arrived = (arrival, self.probe.at_mouth_fields(arrival) if self.probe else {})
        deadline = self._bite_deadline
        tilt_at = deadline - ctx.settings.bite_timeout_s + ctx.settings.spoon_tilt_after_s
        fields = self._arrived[1]
        result = "timeout"
        empty_in_a_row = 0
        while ctx.now() < deadline:
            if ctx.settings.spoon_tilt is SpoonTilt.AFTER and not self.tilted and ctx.now() >= tilt_at:
                await ctx.fire("tilt")
                return
            check = await self._spoon_check()
            # Two empty checks in a row: one frame with the spoon half out of view is not a bite.
            empty_in_a_row = empty_in_a_row + 1 if check.empty else 0
            if empty_in_a_row >= 2:
                result = "taken"
                break
        ctx.set_camera("spoon", 0.0)
        self._bite_deadline = None
        est, _ = ctx.mouth_estimate()
        if self.probe is not None:
            fields = {**fields, **self.probe.bite_fields()}
        grams = meal.last_check.estimated_grams if meal.last_check else None
        if meal.portion is not None and meal.portion.stopped:
            grams = meal.portion.estimated_grams
        meal.bite_result = result
        if result == "taken":
            meal.bites_taken += 1
            meal.grams.append(grams or 0.0)
        self._publish_bite(meal, result, grams, est, fields)
        self._new_bite = True
        await ctx.next("bite_done", S.RETREATING)

    async def _tilt(self) -> None:
        """Tip the spoon forward about its tip, slowly (for people who cannot take food off a level
        spoon); then the wait for the bite goes on where it was. The retreat levels the spoon again."""
        ctx = self.ctx
        pose = ctx.kin.tool_pose(ctx.joint_positions())
        if not self.tilted:  # resumed after a pause: go on from the level pose it started at
            self.tilted = True
            self._tilt_from = pose
        start = self._tilt_from
        rate = math.radians(TILT_RATE_DPS)
        angle = math.radians(ctx.settings.spoon_tilt_deg)
        done = min(angle, angle_between(start[:3, :3], pose[:3, :3]))
        goal = tilt_goal(start[:3, 3], start[:3, :3], angle, rate, ctx.now() - done / rate)
        speed = SpeedProfile(
            far_speed=ctx.settings.speed_near_mps,
            near_speed=ctx.settings.speed_near_mps,
            far_distance=ctx.settings.near_face_m,
            angular_speed=rate * 1.5,  # a little above the ramp so the spoon keeps up with it
        )
        ends = ctx.now() + (angle - done) / rate
        while True:
            step = await self._move("tilt", goal, speed=speed)
            if step.result is not MotionResult.REACHED:
                raise SafetyFault(f"tilt: {step.result}")
            if ctx.now() >= ends:
                break
        await ctx.fire("tilted")

    def _publish_bite(
        self,
        meal: MealRun,
        result: str,
        grams: float | None,
        est: MouthEstimate | None,
        truth: dict[str, Any],
    ) -> None:
        self.ctx.publish_result(
            Bite(
                meal_id=meal.meal_id,
                bite_index=meal.bite_index,
                result=result,
                estimated_grams=None if grams is None else round(grams, 2),
                rescoops=max(0, meal.attempt - 1),
                mouth_estimate=None if est is None else _rounded(est.position),
                path_length_m=round(meal.bite_path_m, 4),
                duration_s=round(self.ctx.now() - meal.bite_started, 3),
                truth=truth,
                max_contact_n=self.ctx.contact_peak_n(),
                **self._result_fields(meal.portion),
            )
        )

    def _result_fields(self, portion: PortionScoop | None) -> dict[str, Any]:
        """The bowl's food and name, and what portion control did (when it was on)."""
        return {**self._bite_food(), **(portion.fields() if portion is not None else {})}

    def _bite_food(self) -> dict[str, str]:
        bowl = self._bite_bowl or self.bowl or self.feeding_bowl()
        return {"food": bowl.food, "bowl": bowl.name}

    async def _retreat(self) -> None:
        """Back away from the face first, then home. Cancel always finishes this."""
        ctx = self.ctx
        meal = self.meal
        interrupted = meal is not None and meal.bite_result in ("cancelled", "skipped") and not self._new_bite
        if interrupted and meal is not None:
            self._publish_bite(meal, meal.bite_result, None, ctx.mouth_estimate()[0], {})
            self._new_bite = True
        tool = ctx.tool_position()
        est, _ = ctx.mouth_estimate()
        mouth = est.position if est is not None else ctx.fallback_mouth()
        if np.linalg.norm(tool - mouth) < ctx.settings.stand_off_m:
            back = pose_in_front(mouth, ctx.settings.stand_off_m, self._geometry())
            speed = self._recovery_speed() if ctx.displaced else None  # after a reset: crawl out
            await self._move("back_off", fixed_goal(*back), speed=speed)
        step = await self._move("home", ctx.home_goal())
        if step.result is not MotionResult.REACHED:
            raise SafetyFault(f"could not get back home: {step.result}")
        ctx.arm_home()
        if self._ending_meal:
            await ctx.fire("retreated")
            self._end_meal_record("ended")
            ctx.publish_state(Core.IDLE, "end_meal")
            return
        await ctx.fire("retreated")

    # ------------------------------------------------------------------ the meal record

    def _resumable_id(self) -> str | None:
        return None if self.resumable is None else self.resumable.meal_id

    def _open_meal(self, resume: ResumableMeal | None = None) -> None:
        """A new meal, or (``resume``) the one a crash interrupted: same id, bites counted on."""
        now = self.ctx.now()
        if resume is not None:
            self.meal = MealRun(
                meal_id=resume.meal_id,
                food=resume.food or self.config_food,
                started=now,
                bite_index=resume.last_bite_index,
                bites_taken=resume.bites_taken,
            )
        else:
            self.meal = MealRun(
                meal_id=f"meal-{uuid.uuid4().hex[:12]}",
                food=self._meal_food or self.config_food,
                started=now,
            )
        self.resumable = None  # a new meal leaves the interrupted one as it is, in the log
        self._ending_meal = False
        self._new_bite = True
        self.spoon_cal = None  # each meal checks the empty spoon again (a new spoon, new light)
        self._portion_spoon_over.clear()
        self.ctx.publish(
            EventKind.MEAL,
            action="started" if resume is None else "resumed",
            meal_id=self.meal.meal_id,
            food=self.meal.food,
            autonomy=self.ctx.settings.autonomy.value,
            reason="" if resume is None else "resumed after the daemon restarted",
        )

    def _require_meal(self) -> MealRun:
        if self.meal is None:
            raise SafetyFault("no meal is open")
        return self.meal

    def _end_meal_record(self, reason: str) -> None:
        meal = self.meal
        if meal is None:
            return
        self.ctx.publish(
            EventKind.MEAL,
            action="ended",
            meal_id=meal.meal_id,
            food=meal.food,
            autonomy=self.ctx.settings.autonomy.value,
            reason=reason,
            bites=meal.bites_taken,
            path_length_m=round(meal.meal_path_m, 3),
        )
        self.meal = None
        self._ending_meal = False
        self._new_bite = True
        self.ctx.clear_pending()


def _requested_mode(setting: PortionControl) -> PortionMode | None:
    """The estimator a setting asks for; None for auto (either may run: both ranges apply)."""
    return {PortionControl.AREA_2D: PortionMode.AREA_2D, PortionControl.VOLUME_3D: PortionMode.VOLUME_3D}.get(
        setting
    )


FLOW = FeedFlow
