"""The FastAPI application: REST under /api/v1, the WebSocket, /metrics, /docs and the dashboard at /."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request, Response
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles
from starlette.middleware.base import RequestResponseEndpoint

import feedd
from api.access import Access
from api.context import ApiContext
from api.daemon_surface import ServedDaemon
from api.edge import EdgeGuard, EdgeRules, document_edge
from api.errors import install_error_handlers
from api.metrics import FeeddMetrics
from api.routes import calibration, cameras, commands, inputs, meals, metrics, results, settings, status
from api.settings import SettingsService
from api.ws import websocket_endpoint

log = logging.getLogger(__name__)

API_PREFIX = "/api/v1"
STATIC_DIR = Path(__file__).resolve().parent / "static"
# The dashboard works offline: everything it loads comes from this server.
CSP = (
    "default-src 'self'; img-src 'self' data: blob:; connect-src 'self' ws: wss:; "
    "style-src 'self' 'unsafe-inline'; script-src 'self'; frame-ancestors 'none'"
)


def _swagger_assets() -> Path | None:
    """Swagger UI's files from the swagger-ui-bundle wheel, so /docs needs no CDN."""
    try:
        import swagger_ui_bundle
    except ImportError:
        return None
    path = Path(swagger_ui_bundle.swagger_ui_path)
    return path if (path / "swagger-ui-bundle.js").exists() else None


def _document_edge(app: FastAPI) -> None:
    """The schema lists the edge's answers (403, 408, 413, 415) on every operation."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = build()
            document_edge(schema)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def create_app(daemon: ServedDaemon) -> FastAPI:
    """The API of a started daemon. Serving it (``serve_api``) also ends its streams on shutdown."""
    ctx = ApiContext(
        daemon=daemon,
        access=Access.from_config(daemon.config.api),
        settings=SettingsService(daemon),
        metrics=FeeddMetrics(daemon),
    )

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        ctx.metrics.start()
        # Building the OpenAPI schema takes about 0.1 s of pure Python; done on the first /openapi.json
        # (the dashboard's settings form asks for it) it stalled the control loop past the watchdog.
        await asyncio.to_thread(_app.openapi)
        ctx.settings.adopt_daemon_profile()
        try:
            yield
        finally:
            ctx.stopping.set()
            await ctx.metrics.stop()

    swagger = _swagger_assets()
    app = FastAPI(
        title="feedd",
        version=getattr(feedd, "__version__", "0.1.0"),
        description="Control daemon of an assistive feeding robot: status, commands, settings, meal log, "
        "cameras. Tokens: `Authorization: Bearer <token>` or `?token=`. Live events: WebSocket "
        f"`{API_PREFIX}/ws`.",
        lifespan=lifespan,
        docs_url=None if swagger else "/docs",
        redoc_url=None,
    )
    app.state.ctx = ctx
    install_error_handlers(app)

    origins = list(daemon.config.api.cors_origins)
    if origins:  # no CORS headers at all unless configured
        app.add_middleware(
            CORSMiddleware,
            allow_origins=origins,
            allow_methods=["GET", "POST", "PUT", "PATCH", "DELETE"],
            allow_headers=["Authorization", "Content-Type"],
        )

    @app.middleware("http")
    async def security_headers(request: Request, call_next: RequestResponseEndpoint) -> Response:
        response = await call_next(request)
        if not request.url.path.startswith("/docs"):
            response.headers.setdefault("Content-Security-Policy", CSP)
        response.headers.setdefault("X-Content-Type-Options", "nosniff")
        return response

    # Outermost: Host, Origin, token, Content-Type and body size are checked before anything else runs.
    app.add_middleware(
        EdgeGuard,
        rules=EdgeRules.from_config(daemon.config.api, ctx.access),
        access=ctx.access,
        metrics=ctx.metrics,
    )
    _document_edge(app)

    for module in (status, commands, settings, meals, results, cameras, calibration, inputs):
        app.include_router(module.router, prefix=API_PREFIX)
    app.include_router(metrics.router)
    app.add_api_websocket_route(f"{API_PREFIX}/ws", websocket_endpoint)

    if swagger is not None:
        app.mount("/docs/assets", StaticFiles(directory=swagger), name="swagger-assets")

        @app.get("/docs", include_in_schema=False)
        async def docs() -> HTMLResponse:
            return get_swagger_ui_html(
                openapi_url="/openapi.json",
                title="feedd API",
                swagger_js_url="/docs/assets/swagger-ui-bundle.js",
                swagger_css_url="/docs/assets/swagger-ui.css",
                swagger_favicon_url="/docs/assets/favicon-32x32.png",
            )

    app.mount("/", StaticFiles(directory=STATIC_DIR, html=True), name="dashboard")
    return app
