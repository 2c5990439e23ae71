"""One way to send a command from the API, shared by REST and the WebSocket: same checks, same answers."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from api.access import Role
from api.daemon_surface import ServedDaemon
from api.errors import ApiError
from feedd.commands import Command, CommandKind, CommandResult, CommandSource

# A viewer may stop the robot (see access.py); every other command needs an operator.
VIEWER_COMMANDS = frozenset({CommandKind.ESTOP})


def role_needed(kind: CommandKind) -> Role:
    return Role.VIEWER if kind in VIEWER_COMMANDS else Role.OPERATOR


def parse_kind(raw: Any) -> CommandKind:
    try:
        return CommandKind(raw)
    except ValueError:
        known = ", ".join(k.value for k in CommandKind)
        raise ApiError("bad_input", f"unknown command {raw!r}; commands are {known}", status=422) from None


async def send_command(
    daemon: ServedDaemon, kind: CommandKind, args: Mapping[str, Any], source: CommandSource, role: Role
) -> CommandResult:
    """Route one command; a refusal raises ApiError (409 with the reason and the stable code)."""
    if role < role_needed(kind):
        raise ApiError("forbidden", f"{kind.value} needs the operator role; this token is a viewer's")
    result = await daemon.submit(Command(kind, source, dict(args)))
    if not result.accepted:
        raise ApiError.refused(result)
    return result
