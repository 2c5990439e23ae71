"""POST /commands/{command}: every command of the state machine, refused with 409 and a reason."""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, Body, Query

from api.commanding import send_command
from api.context import Context, Viewer
from api.errors import error_responses
from api.models import CommandBody, CommandRecordOut, CommandResultOut, CommandsPage, page
from feedd.commands import CommandKind, CommandSource

router = APIRouter(tags=["commands"], responses=error_responses(401, 403, 422))


@router.post(
    "/commands/{command}",
    response_model=CommandResultOut,
    responses=error_responses(409),
    summary="Send a command: go, cancel, pause, resume, skip, rescoop, estop, reset, start_meal, end_meal",
    description="Taken: 200 with the state before and after. Refused by the current state: 409 with the "
    "reason and a stable code (command_refused, not_available, robot_moving, ...). E-stop is always taken "
    "and may be sent with a viewer token; every other command needs an operator.",
)
async def post_command(
    command: CommandKind,
    ctx: Context,
    role: Viewer,
    body: Annotated[CommandBody | None, Body()] = None,
) -> dict[str, Any]:
    args = body.args if body is not None else {}
    result = await send_command(ctx.daemon, command, args, CommandSource.HTTP, role)
    return result.as_dict()


@router.get("/commands", response_model=CommandsPage, summary="Commands from the log, newest first")
async def list_commands(
    ctx: Context,
    _role: Viewer,
    meal_id: Annotated[str | None, Query(max_length=128)] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
) -> dict[str, Any]:
    rows = await asyncio.to_thread(ctx.daemon.store.list_commands, meal_id, limit + 1, offset)
    return page([CommandRecordOut.model_validate(r.as_dict()) for r in rows], limit, offset)
