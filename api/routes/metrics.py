"""GET /metrics in Prometheus' text format."""

from __future__ import annotations

from fastapi import APIRouter, Response

from api.context import Context, Viewer
from api.errors import error_responses
from api.metrics import CONTENT_TYPE

router = APIRouter(tags=["metrics"], responses=error_responses(401, 403))


@router.get(
    "/metrics",
    response_class=Response,
    responses={200: {"content": {"text/plain": {}}, "description": "Prometheus text format"}},
    summary="Prometheus metrics: commands, state durations, bites, re-scoops, perception, control ticks",
)
async def metrics(ctx: Context, _role: Viewer) -> Response:
    return Response(ctx.metrics.render(), media_type=CONTENT_TYPE)
