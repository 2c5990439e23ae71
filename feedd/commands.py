"""Commands: what every input (HTTP, WebSocket, UDP, speech, switch, LSL) turns what it received into.

An input never touches the state machine: it builds a ``Command`` with its source and hands it to the
one ``CommandRouter``. The router answers every command with a ``CommandResult``: taken, or refused
with a reason and a stable code (HTTP 409 at the API edge).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol


class CommandKind(StrEnum):
    START_MEAL = "start_meal"
    GO = "go"
    CANCEL = "cancel"
    PAUSE = "pause"
    RESUME = "resume"
    SKIP = "skip"
    RESCOOP = "rescoop"
    ESTOP = "estop"
    RESET = "reset"
    END_MEAL = "end_meal"
    RESUME_MEAL = "resume_meal"  # reopen the meal a crash interrupted (same meal, bites count on)
    # Richer commands of the flows that join the feed flow (drink, give) and of speech.
    FEED = "feed"
    DRINK = "drink"
    GIVE = "give"
    OPEN = "open"
    MORE = "more"
    LESS = "less"
    SELECT = "select"


class CommandSource(StrEnum):
    HTTP = "http"
    WS = "ws"
    UDP = "udp"
    SPEECH = "speech"
    SWITCH = "switch"
    LSL = "lsl"
    MOUTH = "mouth"  # the mouth held open at the spoon (feedd/inputs/mouth_open.py)
    CLI = "cli"
    AUTO = "auto"  # auto-continue timers of the controller itself


_ids = itertools.count(1)


@dataclass(frozen=True)
class Command:
    kind: CommandKind
    source: CommandSource
    args: Mapping[str, Any] = field(default_factory=dict)
    id: int = field(default_factory=lambda: next(_ids))


@dataclass(frozen=True)
class CommandResult:
    command: Command
    accepted: bool
    state_before: str
    state_after: str
    reason: str = ""
    code: str = "ok"

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.command.id,
            "command": self.command.kind.value,
            "source": self.command.source.value,
            "args": dict(self.command.args),
            "accepted": self.accepted,
            "state_before": self.state_before,
            "state_after": self.state_after,
            "reason": self.reason,
            "code": self.code,
        }


class CommandRouter(Protocol):
    """The only path into the state machine."""

    async def submit(self, command: Command) -> CommandResult: ...
