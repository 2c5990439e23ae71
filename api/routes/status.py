"""GET /status: what the robot does, what it waits for and why, and the health of its parts."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from api.context import Context, Viewer
from api.errors import error_responses
from api.models import StatusOut

router = APIRouter(tags=["status"], responses=error_responses(401, 403))


@router.get("/status", response_model=StatusOut, summary="State, what the robot waits for, meal, health")
async def get_status(ctx: Context, _role: Viewer) -> dict[str, Any]:
    return ctx.status()
