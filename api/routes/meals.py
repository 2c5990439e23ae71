"""Meals and their bites from the log, and the faults it recorded; paged, newest first."""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, Path, Query

from api.context import Context, Viewer
from api.errors import error_responses
from api.models import FaultOut, FaultsPage, MealOut, MealsPage, MealSummaryOut, page

router = APIRouter(tags=["meals"], responses=error_responses(401, 403, 422))

Limit = Annotated[int, Query(ge=1, le=500, description="Page size.")]
Offset = Annotated[int, Query(ge=0, le=1_000_000, description="Items to skip.")]


@router.get("/meals", response_model=MealsPage, summary="Meals, newest first")
async def list_meals(ctx: Context, _role: Viewer, limit: Limit = 20, offset: Offset = 0) -> dict[str, Any]:
    rows = await asyncio.to_thread(ctx.daemon.store.list_meals, limit + 1, offset)
    return page([MealSummaryOut.model_validate(r.as_dict()) for r in rows], limit, offset)


@router.get(
    "/meals/{meal_id}",
    response_model=MealOut,
    responses=error_responses(404),
    summary="One meal with its bites",
)
async def get_meal(
    meal_id: Annotated[str, Path(min_length=1, max_length=128)], ctx: Context, _role: Viewer
) -> dict[str, Any]:
    meal = await asyncio.to_thread(ctx.daemon.store.get_meal, meal_id)
    return meal.as_dict()


@router.get("/faults", response_model=FaultsPage, summary="Faults from the log, newest first")
async def list_faults(
    ctx: Context,
    _role: Viewer,
    meal_id: Annotated[str | None, Query(max_length=128)] = None,
    limit: Limit = 50,
    offset: Offset = 0,
) -> dict[str, Any]:
    rows = await asyncio.to_thread(ctx.daemon.store.list_faults, meal_id, limit + 1, offset)
    return page([FaultOut.model_validate(r.as_dict()) for r in rows], limit, offset)
