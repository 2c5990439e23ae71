"""What every route and the WebSocket share: the daemon, access rules, settings, metrics, shutdown."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import Annotated, Any

from fastapi import Depends, Request
from fastapi.security import APIKeyQuery, HTTPAuthorizationCredentials, HTTPBearer

from api.access import TOKEN_QUERY_PARAM, Access, Role
from api.daemon_surface import ServedDaemon
from api.metrics import FeeddMetrics
from api.settings import SettingsService


@dataclass
class ApiContext:
    daemon: ServedDaemon
    access: Access
    settings: SettingsService
    metrics: FeeddMetrics
    stopping: asyncio.Event = field(default_factory=asyncio.Event)
    ws_clients: set[Any] = field(default_factory=set)  # the WebSocket clients connected now
    dropped_by_gone_clients: int = 0

    def telemetry_dropped(self) -> int:
        """Telemetry events dropped so far for slow WebSocket clients (connected or gone)."""
        return self.dropped_by_gone_clients + sum(client.sub.dropped for client in self.ws_clients)

    def status(self) -> dict[str, Any]:
        """The controller's status with what the API adds: the active profile, clients, mouth age."""
        status = dict(self.daemon.status())
        mouth = status.get("mouth")
        status["mouth_age_s"] = None if not mouth else mouth.get("age_s")
        status["profile"] = self.settings.active
        status["clients"] = len(self.ws_clients)
        return status


def get_context(request: Request) -> ApiContext:
    ctx = request.app.state.ctx
    assert isinstance(ctx, ApiContext)
    return ctx


_bearer = HTTPBearer(auto_error=False, description="A viewer or operator token (api.*_tokens).")
_query = APIKeyQuery(
    name=TOKEN_QUERY_PARAM,
    auto_error=False,
    description="The token as a query parameter (for <img> and WebSocket).",
)

Context = Annotated[ApiContext, Depends(get_context)]


def _role(
    ctx: Context,
    bearer: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    query: Annotated[str | None, Depends(_query)],
    needed: Role,
) -> Role:
    token = bearer.credentials if bearer is not None else query
    return ctx.access.require(token, needed)


def viewer_role(
    ctx: Context,
    bearer: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    query: Annotated[str | None, Depends(_query)],
) -> Role:
    return _role(ctx, bearer, query, Role.VIEWER)


def operator_role(
    ctx: Context,
    bearer: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    query: Annotated[str | None, Depends(_query)],
) -> Role:
    return _role(ctx, bearer, query, Role.OPERATOR)


Viewer = Annotated[Role, Depends(viewer_role)]
Operator = Annotated[Role, Depends(operator_role)]
