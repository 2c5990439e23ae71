"""Serving the API inside the daemon's process and event loop (one process, no extra thread).

``serve_api(daemon, config, stop_event)`` runs uvicorn until ``stop_event`` is set, then ends the
streams and WebSockets and shuts the server down; the daemon owns the signals (the CLI sets the event
on SIGINT/SIGTERM) and halts the arm after this returns.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sys
from collections.abc import Iterator

import uvicorn
from fastapi import FastAPI

from api.access import check_bind
from api.app import create_app
from api.context import ApiContext
from api.daemon_surface import ServedDaemon
from api.edge import server_options
from feedd.config import Config
from feedd.errors import FeeddError

__all__ = ["ApiServer", "check_bind", "create_app", "serve_api"]

log = logging.getLogger(__name__)

GRACEFUL_SHUTDOWN_S = 3


class _Server(uvicorn.Server):
    """uvicorn without its own signal handlers: the daemon decides when to stop."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


class ApiServer:
    """uvicorn serving ``app`` on the running loop; ``start`` returns once the port is bound."""

    def __init__(self, app: FastAPI, host: str, port: int, *, log_level: str = "warning") -> None:
        self.app = app
        config = uvicorn.Config(
            app,
            host=host,
            port=port,
            log_level=log_level,
            lifespan="on",
            timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
            ws_ping_interval=10.0,
            ws_ping_timeout=10.0,
            **server_options(),  # header size, head deadline, keep-alive, WebSocket frame size
        )
        self._server = _Server(config)
        self._task: asyncio.Task[None] | None = None

    @property
    def port(self) -> int:
        """The bound port (useful with port 0)."""
        servers = getattr(self._server, "servers", [])
        for server in servers:
            for sock in server.sockets:
                return int(sock.getsockname()[1])
        return int(self._server.config.port)

    async def start(self) -> None:
        self._task = asyncio.create_task(self._serve(), name="feedd-api")
        while not self._server.started:
            if self._task.done():
                await self._task  # raises why it could not start
                raise FeeddError("the API server stopped while starting")
            await asyncio.sleep(0.01)

    async def _serve(self) -> None:
        try:
            await self._server.serve()
        except SystemExit as exc:  # uvicorn exits on a failed bind or lifespan; say so instead
            raise FeeddError(
                f"the API could not start on {self._server.config.host}:{self._server.config.port} "
                "(see the log above: port in use?)",
                code="api_start_failed",
            ) from exc

    async def stop(self) -> None:
        ctx = self.app.state.ctx
        if isinstance(ctx, ApiContext):
            ctx.stopping.set()  # MJPEG streams and WebSockets end now, so shutdown does not wait on them
        self._server.should_exit = True
        if self._task is not None:
            await self._task

    async def wait(self) -> None:
        if self._task is not None:
            await asyncio.shield(self._task)


async def serve_api(daemon: ServedDaemon, config: Config, stop_event: asyncio.Event) -> None:
    """Serve the API for ``daemon`` until ``stop_event`` is set.

    A bind that others can reach without tokens is refused (ConfigError, saying why), and so is a port
    that cannot be bound; either sets ``stop_event`` so the daemon stops too.
    """
    try:
        check_bind(config.api)
        server = ApiServer(create_app(daemon), config.api.host, config.api.port)
        await server.start()
    except BaseException:
        stop_event.set()
        raise
    print(
        f"feedd API on http://{config.api.host}:{server.port}/ (docs at /docs)", file=sys.stderr, flush=True
    )
    stopper = asyncio.create_task(stop_event.wait())
    served = asyncio.create_task(server.wait())
    try:
        await asyncio.wait({stopper, served}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        stopper.cancel()
        await server.stop()
        stop_event.set()  # the server ended by itself (it should not): the daemon stops with it
        with contextlib.suppress(asyncio.CancelledError):
            await served
