"""WebSocket /api/v1/ws: a snapshot on connect, then every bus event, heartbeats, and commands back.

Frames are JSON objects with a ``type``:
  server -> client  snapshot {status, settings, last, seq} | event {kind, seq, stamp, data}
                    | heartbeat {clock, seq, dropped} | result {ref, result}
                    | error {ref, code, message, status}
  client -> server  command {command, args, ref} | ping {ref}
A command is answered exactly as over REST: the same result, or the same error body and code.

A slow client never slows the daemon: the bus offers events to a bounded subscription and never waits;
telemetry is dropped oldest first for this client alone. If the client falls so far behind that state
events would be lost, it is closed (1013) and reconnects to a fresh snapshot.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from typing import Any

from fastapi import WebSocket, WebSocketDisconnect
from starlette.websockets import WebSocketState

from api.access import TOKEN_QUERY_PARAM, Role, token_from
from api.commanding import parse_kind, send_command
from api.context import ApiContext
from api.errors import ApiError, ws_error_frame
from api.models import to_json
from feedd.commands import CommandSource
from feedd.events import Subscription

log = logging.getLogger(__name__)

QUEUE_SIZE = 512  # events held for one client: a few seconds of telemetry at full rate
HEARTBEAT_S = 2.0
CLOSE_AUTH = {401: 4401, 403: 4403}  # 4000-4999: application codes; the reason says why
CLOSE_OVERFLOW = 1013  # "try again later": the client fell behind and should reconnect
CLOSE_GOING_AWAY = 1001
CLOSE_TIMEOUT_S = 2.0


class _Client:
    def __init__(self, ctx: ApiContext, websocket: WebSocket, role: Role, sub: Subscription) -> None:
        self.ctx = ctx
        self.ws = websocket
        self.role = role
        self.sub = sub
        self._send_lock = asyncio.Lock()  # one writer at a time: events, replies and heartbeats interleave
        self.last_seq = 0

    async def send(self, frame: dict[str, Any]) -> None:
        async with self._send_lock:
            await self.ws.send_text(to_json(frame))

    def snapshot(self) -> dict[str, Any]:
        bus = self.ctx.daemon.bus
        last = {kind.value: event.as_dict() for kind, event in bus.last.items()}
        seq = max((e.seq for e in bus.last.values()), default=0)
        return {
            "type": "snapshot",
            "status": self.ctx.status(),
            "settings": self.ctx.settings.current.model_dump(mode="json"),
            "role": self.role.name.lower(),
            "last": last,
            "seq": seq,
        }

    async def pump_events(self) -> int:
        """Send bus events until the subscription closes; returns the close code to use."""
        async for event in self.sub:
            self.last_seq = event.seq
            await self.send({"type": "event", **event.as_dict()})
        return CLOSE_GOING_AWAY if self.ctx.stopping.is_set() else CLOSE_OVERFLOW

    async def heartbeats(self) -> None:
        while True:
            await asyncio.sleep(HEARTBEAT_S)
            clock = self.ctx.daemon.controller.status().get("clock")
            await self.send(
                {"type": "heartbeat", "clock": clock, "seq": self.last_seq, "dropped": self.sub.dropped}
            )

    async def receive_commands(self) -> None:
        while True:
            text = await self.ws.receive_text()
            ref: Any = None
            try:
                message = json.loads(text)
                if not isinstance(message, dict):
                    raise ApiError("bad_input", "a message is a JSON object with a type", status=422)
                ref = message.get("ref")
                await self._handle(message, ref)
            except json.JSONDecodeError as err:
                await self.send(ws_error_frame(ApiError("bad_input", f"not JSON: {err.msg}", status=422)))
            except ApiError as err:
                await self.send(ws_error_frame(err, ref))

    async def _handle(self, message: dict[str, Any], ref: Any) -> None:
        kind = message.get("type")
        if kind == "ping":
            await self.send({"type": "pong", "ref": ref})
            return
        if kind != "command":
            raise ApiError("bad_input", f"unknown message type {kind!r} (command or ping)", status=422)
        unknown = set(message) - {"type", "command", "args", "ref"}
        if unknown:
            raise ApiError("bad_input", f"unknown fields {sorted(unknown)}", status=422)
        args = message.get("args", {})
        if not isinstance(args, dict):
            raise ApiError("bad_input", "args must be an object", status=422)
        command = parse_kind(message.get("command"))
        result = await send_command(self.ctx.daemon, command, args, CommandSource.WS, self.role)
        await self.send({"type": "result", "ref": ref, "result": result.as_dict()})


async def websocket_endpoint(websocket: WebSocket) -> None:
    ctx = websocket.app.state.ctx
    assert isinstance(ctx, ApiContext)
    token = token_from(websocket.headers.get("authorization"), websocket.query_params.get(TOKEN_QUERY_PARAM))
    await websocket.accept()
    try:
        role = ctx.access.require(token, Role.VIEWER)
    except ApiError as err:
        # Accept, then say why: a browser never sees the HTTP status of a refused handshake.
        await websocket.send_text(json.dumps(ws_error_frame(err)))
        await websocket.close(code=CLOSE_AUTH.get(err.status, 4403), reason=err.code)
        return
    sub = ctx.daemon.bus.subscribe(maxsize=QUEUE_SIZE)  # before the snapshot: no event falls in between
    client = _Client(ctx, websocket, role, sub)
    ctx.ws_clients.add(client)
    ctx.metrics.ws_clients.inc()
    close_code = CLOSE_GOING_AWAY
    tasks: list[asyncio.Task[Any]] = []
    try:
        await client.send(client.snapshot())
        pump = asyncio.create_task(client.pump_events())
        tasks = [
            pump,
            asyncio.create_task(client.receive_commands()),
            asyncio.create_task(client.heartbeats()),
            asyncio.create_task(ctx.stopping.wait()),
        ]
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        if pump in done and not pump.cancelled() and pump.exception() is None:
            close_code = pump.result()
            if close_code == CLOSE_OVERFLOW:
                ctx.metrics.ws_overflows.inc()
                log.warning("closing a WebSocket client that fell behind (%d events dropped)", sub.dropped)
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass  # the client went away
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, RuntimeError, OSError):
                await task
        ctx.ws_clients.discard(client)
        ctx.metrics.ws_dropped.inc(sub.dropped)
        ctx.dropped_by_gone_clients += sub.dropped
        sub.close()
        ctx.metrics.ws_clients.dec()
        if (
            websocket.application_state is WebSocketState.CONNECTED
            and websocket.client_state is WebSocketState.CONNECTED
        ):
            # bounded: a client that stopped reading would hold the close handshake forever
            with contextlib.suppress(RuntimeError, OSError, TimeoutError):
                await asyncio.wait_for(websocket.close(code=close_code), CLOSE_TIMEOUT_S)
