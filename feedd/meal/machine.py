"""The meal state machine: states, transitions, and which command each state takes.

The machine decides; it does not move. The controller (controller.py) owns the motions and fires the
internal triggers (``scooped``, ``at_mouth``, ...) when a step finishes. Commands from people map to
the public triggers; a command the current state does not take is refused with a reason a caregiver
can read. The drink and give flows join as more step states and their own internal triggers, in the
same table: a flow is a list of transitions, not a new machine.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from feedd.commands import CommandKind


class State(StrEnum):
    IDLE = "idle"
    CALIBRATING = "calibrating"
    AWAITING_GO = "awaiting_go"
    ACQUIRING = "acquiring"
    VERIFYING = "verifying"
    TO_STANDOFF = "to_standoff"
    APPROACHING = "approaching"
    WAITING_BITE = "waiting_bite"
    RETREATING = "retreating"
    PAUSED = "paused"
    ESTOPPED = "estopped"
    FAULT = "fault"


# The robot is moving in these; settings are locked and "one motion at a time" holds.
MOVING = frozenset(
    {State.CALIBRATING, State.ACQUIRING, State.TO_STANDOFF, State.APPROACHING, State.RETREATING}
)
# Busy = moving, or holding still in the middle of a step (the spoon check).
BUSY = MOVING | {State.VERIFYING}
# The steps a go can start from awaiting_go.
GATED_STEPS = (State.ACQUIRING, State.TO_STANDOFF, State.APPROACHING, State.RETREATING)

DESCRIPTIONS: dict[State, str] = {
    State.IDLE: "resting",
    State.CALIBRATING: "checking the empty spoon",
    State.AWAITING_GO: "waiting for go",
    State.ACQUIRING: "scooping food",
    State.VERIFYING: "looking at the spoon",
    State.TO_STANDOFF: "bringing the spoon in front of the face",
    State.APPROACHING: "bringing the spoon to the mouth",
    State.WAITING_BITE: "waiting for the bite",
    State.RETREATING: "moving the spoon back",
    State.PAUSED: "paused",
    State.ESTOPPED: "stopped by the emergency stop",
    State.FAULT: "stopped by a fault",
}

_MEAL_STATES = [s for s in State if s not in (State.IDLE, State.ESTOPPED, State.FAULT)]
_PAUSABLE = [*sorted(BUSY), State.AWAITING_GO, State.WAITING_BITE]


@dataclass(frozen=True)
class Transition:
    trigger: str
    source: tuple[State, ...]
    dest: State | None  # None: internal (no state change, no on_enter)
    condition: str | None = None  # name of a controller predicate


def _t(
    trigger: str, source: State | list[State], dest: State | None, condition: str | None = None
) -> Transition:
    src = tuple(source) if isinstance(source, list) else (source,)
    return Transition(trigger, src, dest, condition)


FEED_TRANSITIONS: list[Transition] = [
    # people's commands
    _t("start_meal", State.IDLE, State.CALIBRATING, "no_meal_open"),
    _t("resume_meal", State.IDLE, State.CALIBRATING, "no_meal_open_and_resumable"),
    _t("go", State.IDLE, State.RETREATING, "meal_open_and_displaced"),
    _t("go", State.IDLE, State.CALIBRATING, "meal_open_and_uncalibrated"),
    _t("go", State.IDLE, State.ACQUIRING, "meal_open"),
    *[_t("go", State.AWAITING_GO, step, f"pending_is_{step.value}") for step in GATED_STEPS],
    _t("go", State.WAITING_BITE, State.RETREATING),
    _t(
        "cancel",
        [
            State.CALIBRATING,
            State.AWAITING_GO,
            State.ACQUIRING,
            State.VERIFYING,
            State.TO_STANDOFF,
            State.APPROACHING,
            State.WAITING_BITE,
            State.PAUSED,
        ],
        State.RETREATING,
    ),
    _t("skip", [State.AWAITING_GO, State.WAITING_BITE], State.RETREATING),
    _t("rescoop", State.AWAITING_GO, State.ACQUIRING, "spoon_was_checked"),
    _t("pause", _PAUSABLE, State.PAUSED),
    *[_t("resume", State.PAUSED, s, f"paused_from_{s.value}") for s in _PAUSABLE],
    _t("end_meal", State.IDLE, None, "meal_open"),
    _t("end_meal", [State.AWAITING_GO, State.WAITING_BITE], State.RETREATING),
    _t("estop", list(State), State.ESTOPPED),
    _t("reset", [State.ESTOPPED, State.FAULT], State.IDLE),
    # the controller's own triggers, fired when a step finishes
    _t("calibrated", State.CALIBRATING, State.IDLE),
    _t("calibrated_go", State.CALIBRATING, State.ACQUIRING),  # a go found the spoon uncalibrated
    _t("scooped", State.ACQUIRING, State.VERIFYING),
    _t("scoop_ok", State.VERIFYING, State.TO_STANDOFF),
    _t("scoop_short", State.VERIFYING, State.ACQUIRING),
    _t("no_food", State.VERIFYING, State.RETREATING),
    _t("at_standoff", State.TO_STANDOFF, State.APPROACHING),
    _t("at_mouth", State.APPROACHING, State.WAITING_BITE),
    _t("bite_done", State.WAITING_BITE, State.RETREATING),
    _t("face_lost", [State.TO_STANDOFF, State.APPROACHING], State.RETREATING),
    _t("retreated", State.RETREATING, State.IDLE),
    _t("hold", [*sorted(BUSY), State.WAITING_BITE], State.AWAITING_GO),
    _t("fail", [s for s in State if s is not State.ESTOPPED], State.FAULT),
]

# Commands that map one-to-one on a trigger of the same name.
TRIGGER_COMMANDS = frozenset(
    {
        CommandKind.START_MEAL,
        CommandKind.RESUME_MEAL,
        CommandKind.GO,
        CommandKind.CANCEL,
        CommandKind.SKIP,
        CommandKind.RESCOOP,
        CommandKind.PAUSE,
        CommandKind.RESUME,
        CommandKind.END_MEAL,
        CommandKind.ESTOP,
        CommandKind.RESET,
    }
)

# Commands of flows that are not built yet: refused in every state, with this reason.
NOT_YET = {
    CommandKind.DRINK: "the drinking flow is not available yet",
    CommandKind.GIVE: "the give-an-object flow is not available yet",
    CommandKind.OPEN: "there is nothing in the gripper to release (the give flow is not available yet)",
    CommandKind.SELECT: "there is only one bowl on this table",
}

_REASONS: dict[tuple[CommandKind, State], str] = {
    (CommandKind.START_MEAL, State.IDLE): "a meal is already open: say go for the next bite, or end the meal",
    (CommandKind.GO, State.IDLE): "no meal is open: start a meal first",
    (CommandKind.RESUME, State.PAUSED): "nothing to resume",
    (CommandKind.END_MEAL, State.IDLE): "no meal is open",
    (CommandKind.RESUME_MEAL, State.IDLE): (
        "there is no interrupted meal to resume (or a meal is open already)"
    ),
    (CommandKind.RESCOOP, State.AWAITING_GO): "the spoon has not been checked yet; go scoops",
    (CommandKind.CANCEL, State.RETREATING): "already moving back; the retreat always finishes",
}


def refusal_reason(kind: CommandKind, state: State) -> str:
    """Why ``kind`` is not taken in ``state``, in words for the person and the caregiver."""
    if state is State.ESTOPPED:
        return "the emergency stop is latched: reset first"
    if state is State.FAULT:
        return "the robot stopped on a fault: reset first"
    if kind in NOT_YET:
        return NOT_YET[kind]
    if (kind, state) in _REASONS:
        return _REASONS[(kind, state)]
    if state is State.PAUSED:
        return "paused: resume or cancel first"
    if kind in (CommandKind.RESET,):
        return "nothing to reset: reset only leaves an emergency stop or a fault"
    if kind is CommandKind.RESUME:
        return "not paused"
    if state in MOVING:
        return f"not while {DESCRIPTIONS[state]}: pause or cancel first"
    return f"{kind.value} is not possible while {DESCRIPTIONS[state]}"
