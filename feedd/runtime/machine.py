"""The runtime's states and transitions, and the one AsyncMachine built from them and the flows'.

The runtime owns five states every flow shares: idle, awaiting_go (a step waits for the person's go),
paused, estopped and fault. A flow declares its own states (``StateSpec``: what each is called, whether
it moves, where cancel goes from it) and its transitions; the common ones (pause and resume, cancel
routing, hold for a go, e-stop, reset, fail) are derived here from those declarations, so the runtime
never names a flow's state. The machine decides; it does not move.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum

from feedd.commands import CommandKind


class Core(StrEnum):
    IDLE = "idle"
    AWAITING_GO = "awaiting_go"
    PAUSED = "paused"
    ESTOPPED = "estopped"
    FAULT = "fault"


@dataclass(frozen=True)
class StateSpec:
    """A state as a flow declares it."""

    state: StrEnum
    description: str  # what the robot is doing, in words for the person
    moving: bool = False  # the arm moves: settings are locked, a go is refused
    busy: bool = False  # moving, or holding still in the middle of a step (settings locked)
    gated: bool = False  # in step autonomy, this step waits in awaiting_go for a go first
    cancel_to: StrEnum | None = None  # where cancel goes from here (None: cancel is refused)
    waits_for: str = ""  # what the person may do here ("" while the robot works)

    @property
    def is_busy(self) -> bool:
        return self.moving or self.busy


CORE_STATES: tuple[StateSpec, ...] = (
    StateSpec(Core.IDLE, "resting", waits_for="a command"),  # when no flow asks for more
    StateSpec(Core.AWAITING_GO, "waiting for go"),
    StateSpec(Core.PAUSED, "paused", waits_for="resume or cancel"),
    StateSpec(
        Core.ESTOPPED,
        "stopped by the emergency stop",
        waits_for="reset, after checking the person and the arm",
    ),
    StateSpec(Core.FAULT, "stopped by a fault"),
)

# Refusals the runtime words itself; a flow adds its own (command, state) reasons.
CORE_REASONS: Mapping[tuple[CommandKind, str], str] = {
    (CommandKind.RESUME, Core.PAUSED): "nothing to resume",
}

# Commands the runtime itself routes on a trigger of the same name; a flow adds its own.
CORE_COMMANDS = frozenset(
    {
        CommandKind.GO,
        CommandKind.CANCEL,
        CommandKind.PAUSE,
        CommandKind.RESUME,
        CommandKind.ESTOP,
        CommandKind.RESET,
    }
)


@dataclass(frozen=True)
class Transition:
    trigger: str
    source: tuple[StrEnum, ...]
    dest: StrEnum | None  # None: internal (no state change, no on_enter)
    condition: Callable[[], bool] | None = None


def transition(
    trigger: str,
    source: StrEnum | Iterable[StrEnum],
    dest: StrEnum | None,
    condition: Callable[[], bool] | None = None,
) -> Transition:
    src = (source,) if isinstance(source, StrEnum) else tuple(source)
    return Transition(trigger, src, dest, condition)


class StateTable:
    """Every state the runtime knows: its own and each flow's, looked up by value or by name.

    ``table.IDLE``, ``table("idle")`` and ``list(table)`` give the declared members themselves, so a
    state compares by identity wherever it came from."""

    def __init__(self, flow_states: Iterable[Sequence[StateSpec]]) -> None:
        specs: dict[str, StateSpec] = {}
        for spec in (*CORE_STATES, *(s for states in flow_states for s in states)):
            if spec.state.value in specs:
                raise ValueError(f"state {spec.state.value!r} is declared twice")
            specs[spec.state.value] = spec
        self.specs: Mapping[str, StateSpec] = specs
        # table.NAME looks a state up by its member name; a name two flows share (drink's and give's
        # CARRYING) is ambiguous there, and only table("value") finds those states.
        names = [spec.state.name for spec in specs.values()]
        self._by_name = {s.state.name: s.state for s in specs.values() if names.count(s.state.name) == 1}
        self._ambiguous = {name for name in names if names.count(name) > 1}
        self.moving = frozenset(s.state for s in specs.values() if s.moving)
        self.busy = frozenset(s.state for s in specs.values() if s.is_busy)
        self.descriptions: Mapping[StrEnum, str] = {s.state: s.description for s in specs.values()}

    def __call__(self, value: str) -> StrEnum:
        try:
            return self.specs[value].state
        except KeyError:
            raise ValueError(f"{value!r} is not a state") from None

    def __iter__(self) -> Iterator[StrEnum]:
        return (spec.state for spec in self.specs.values())

    def __len__(self) -> int:
        return len(self.specs)

    def __getattr__(self, name: str) -> StrEnum:
        try:
            return self.__dict__["_by_name"][name]
        except KeyError:
            if name in self.__dict__.get("_ambiguous", ()):
                raise AttributeError(f"{name} names a state of two flows: look it up by value") from None
            raise AttributeError(name) from None

    def spec(self, state: str) -> StateSpec:
        return self.specs[state]


def common_transitions(
    flow_states: Sequence[StateSpec],
    *,
    hold_cancel_to: StrEnum,
    pending_is: Callable[[StrEnum], Callable[[], bool]],
    paused_from: Callable[[StrEnum], Callable[[], bool]],
    flow_active: Callable[[], bool],
) -> list[Transition]:
    """The transitions every flow has, from its declared states."""
    steps = [s.state for s in flow_states]
    pausable = [*steps, Core.AWAITING_GO]
    return [
        *[transition("go", Core.AWAITING_GO, s.state, pending_is(s.state)) for s in flow_states if s.gated],
        *[transition("cancel", s.state, s.cancel_to) for s in flow_states if s.cancel_to is not None],
        transition("cancel", [Core.AWAITING_GO, Core.PAUSED], hold_cancel_to, flow_active),
        transition("pause", pausable, Core.PAUSED),
        *[transition("resume", Core.PAUSED, s, paused_from(s)) for s in pausable],
        transition("hold", steps, Core.AWAITING_GO),  # a step ends by waiting for a go (step autonomy)
    ]


def safety_transitions(all_states: Iterable[StrEnum]) -> list[Transition]:
    states = list(all_states)
    return [
        transition("estop", states, Core.ESTOPPED),
        transition("reset", [Core.ESTOPPED, Core.FAULT], Core.IDLE),
        transition("fail", [s for s in states if s is not Core.ESTOPPED], Core.FAULT),
    ]


def refusal_reason(
    kind: CommandKind,
    state: StrEnum,
    table: StateTable,
    reasons: Mapping[tuple[CommandKind, str], str],
    not_yet: Mapping[CommandKind, str],
) -> str:
    """Why ``kind`` is not taken in ``state``, in words for the person and the caregiver."""
    if state is Core.ESTOPPED:
        return "the emergency stop is latched: reset first"
    if state is Core.FAULT:
        return "the robot stopped on a fault: reset first"
    if kind in not_yet:
        return not_yet[kind]
    if (kind, state) in reasons:
        return reasons[(kind, state)]
    if (kind, state) in CORE_REASONS:
        return CORE_REASONS[(kind, state)]
    if state is Core.PAUSED:
        return "paused: resume or cancel first"
    if kind is CommandKind.RESET:
        return "nothing to reset: reset only leaves an emergency stop or a fault"
    if kind is CommandKind.RESUME:
        return "not paused"
    if state in table.moving:
        return f"not while {table.descriptions[state]}: pause or cancel first"
    return f"{kind.value} is not possible while {table.descriptions[state]}"
