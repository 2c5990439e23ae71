"""Results of the flows from the meal log, of any kind: sips, hand-overs, tool changes (and scoops and
bites, which GET /meals/{id} also gives). Paged, newest first; a kind with none yet is an empty page."""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, Path, Query

from api.context import Context, Viewer
from api.errors import error_responses
from api.models import ResultOut, ResultsPage, page

router = APIRouter(tags=["meals"], responses=error_responses(401, 403, 422))

Limit = Annotated[int, Query(ge=1, le=500, description="Page size.")]
Offset = Annotated[int, Query(ge=0, le=1_000_000, description="Items to skip.")]
MealId = Annotated[str | None, Query(max_length=128, description="Only this meal's.")]
Kind = Annotated[
    str, Path(pattern=r"^[a-z_][a-z0-9_]{0,62}$", description="A result kind: sip, handover, tool, ...")
]


async def _results(ctx: Context, kind: str, meal_id: str | None, limit: int, offset: int) -> dict[str, Any]:
    rows = await asyncio.to_thread(ctx.daemon.store.list_results, kind, meal_id, limit + 1, offset)
    return {"kind": kind, **page([ResultOut.model_validate(r.as_dict()) for r in rows], limit, offset)}


@router.get("/sips", response_model=ResultsPage, summary="Sips (drink flow), newest first")
async def list_sips(
    ctx: Context, _role: Viewer, meal_id: MealId = None, limit: Limit = 50, offset: Offset = 0
) -> dict[str, Any]:
    return await _results(ctx, "sip", meal_id, limit, offset)


@router.get("/handovers", response_model=ResultsPage, summary="Hand-overs (give flow), newest first")
async def list_handovers(
    ctx: Context, _role: Viewer, meal_id: MealId = None, limit: Limit = 50, offset: Offset = 0
) -> dict[str, Any]:
    return await _results(ctx, "handover", meal_id, limit, offset)


@router.get("/tools", response_model=ResultsPage, summary="Tool changes (spoon, cup, object), newest first")
async def list_tools(
    ctx: Context, _role: Viewer, meal_id: MealId = None, limit: Limit = 50, offset: Offset = 0
) -> dict[str, Any]:
    return await _results(ctx, "tool", meal_id, limit, offset)


@router.get("/results/{kind}", response_model=ResultsPage, summary="Results of any kind, newest first")
async def list_results(
    kind: Kind, ctx: Context, _role: Viewer, meal_id: MealId = None, limit: Limit = 50, offset: Offset = 0
) -> dict[str, Any]:
    return await _results(ctx, kind, meal_id, limit, offset)
