"""The API's edge: what every request and WebSocket passes before any route, body parsing or handshake.

In this order, each refusal a JSON error with a stable code (REST) or an error frame and close 4403
(WebSocket), and the connection closed so an upload stops costing us:

1. **Host** (against DNS rebinding): the bind address or localhost with the bound port, the
   connection's own local address, or ``api.allowed_hosts``; else 403 ``host_refused``.
2. **Origin** (against any web page in a browser on the machine): the request's own origin (the
   dashboard), or ``api.allowed_origins`` / ``api.cors_origins``; else 403 ``origin_refused``. A
   request without Origin is a script (curl); one that a browser marked cross-site
   (``Sec-Fetch-Site``) without saying its origin is refused, except a top-level navigation. A
   WebSocket without Origin (never a browser) is taken only from loopback or when tokens are set.
3. A proxied request (``X-Forwarded-For``, ``Forwarded``) while no tokens are set: 403: a proxy on
   the machine would otherwise make every client of the proxy an operator.
4. **Token** on /api/v1 and /metrics (401), before the body is read.
5. **Content-Type** on POST/PUT/PATCH: ``application/json``, or a WAV type on the audio route (415).
   A browser cannot send either cross-origin without a CORS preflight, which this API does not grant.
6. **Body size** per route: Content-Length over the cap is refused at once (413); the stream is read
   up to the cap only, within a deadline (408), and handed to the route already read.

The server side (``server_options``): h11 (not httptools) so the header size is capped, a deadline
for every request head (slowloris), idle keep-alive timeouts and a small WebSocket message cap. The
API shares its event loop with the control loop, so nothing here parses a hostile body.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import json
import logging
import re
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qs

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

from api.access import TOKEN_QUERY_PARAM, Access, Role, is_loopback, token_from
from api.errors import ApiError, ws_error_frame
from api.metrics import FeeddMetrics
from api.routes.inputs import MAX_WAV_BYTES
from feedd.config import ApiConfig
from feedd.errors import ConfigError
from feedd.inputs.health import RateLimitedLog

log = logging.getLogger(__name__)

API_PREFIX = "/api/v1"
AUDIO_PATH = f"{API_PREFIX}/speech/audio"
MAX_JSON_BYTES = 64 * 1024  # the largest real body (a full settings change) is under 2 KiB
BODY_TIMEOUT_S = 10.0  # the whole body, from the first read; 2 MiB of WAV needs 200 kB/s
HEAD_TIMEOUT_S = 5.0  # request line and headers, from connect or the end of the previous response
KEEP_ALIVE_S = 5  # an idle kept-alive connection
MAX_HEAD_BYTES = 16 * 1024  # request line + headers; a token is under 100 bytes
WS_MAX_MESSAGE_BYTES = 64 * 1024  # a command frame is under 1 KiB
JSON_TYPES = frozenset({"application/json"})
WAV_TYPES = frozenset({"audio/wav", "audio/x-wav", "audio/wave"})
BODY_METHODS = frozenset({"POST", "PUT", "PATCH"})
LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "[::1]"})
WILDCARD_BINDS = frozenset({"0.0.0.0", "::", "[::]", "", "*"})
PROXY_HEADERS = (b"x-forwarded-for", b"forwarded", b"x-real-ip")
CLOSE_REFUSED = 4403
LOG_EVERY_S = 10.0  # a refusal of one code is logged at most this often (the counter counts them all)

_HOSTNAME = re.compile(r"^[a-z0-9_]([a-z0-9_.-]{0,252})$")
_DEFAULT_PORT = {"http": 80, "https": 443, "ws": 80, "wss": 443}

Authority = tuple[str, int | None]  # (host, port); the port None when it is the scheme's default


def parse_authority(value: str) -> Authority | None:
    """``host[:port]`` of a Host header or an origin, lower-cased, IPv6 in brackets; None if malformed."""
    value = value.strip().lower()
    if value.startswith("["):
        end = value.find("]")
        if end < 0:
            return None
        host, rest = value[: end + 1], value[end + 1 :]
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            return None
        if rest and not rest.startswith(":"):
            return None
        port_text = rest[1:] if rest else None
    else:
        host, sep, port_text_raw = value.partition(":")
        port_text = port_text_raw if sep else None
        if not _HOSTNAME.match(host):
            return None
    if port_text is None:
        return host, None
    if not port_text.isdigit() or not 0 < int(port_text) < 65536:
        return None
    return host, int(port_text)


def parse_origin(value: str) -> tuple[str, Authority] | None:
    """``scheme://host[:port]`` as (scheme, authority with the default port dropped); None otherwise."""
    scheme, sep, rest = value.strip().lower().partition("://")
    if not sep or scheme not in ("http", "https"):
        return None  # "null" (a file, a sandboxed frame) and anything else
    authority = parse_authority(rest.rstrip("/"))
    if authority is None:
        return None
    host, port = authority
    return scheme, (host, None if port == _DEFAULT_PORT[scheme] else port)


def _bracketed(host: str) -> str:
    """An address as it is written in a Host header (IPv6 in brackets)."""
    host = host.lower()
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


@dataclass(frozen=True)
class EdgeRules:
    """Which hosts and origins the API answers, from ``[api]``; checked per request."""

    bind_host: str | None  # None for a wildcard bind
    hosts_any_port: frozenset[str]
    hosts_with_port: frozenset[Authority]
    origins: frozenset[Authority]  # with the scheme folded into the port (default ports dropped)
    origin_schemes: frozenset[tuple[str, Authority]]
    tokens_required: bool

    @classmethod
    def from_config(cls, api: ApiConfig, access: Access) -> EdgeRules:
        any_port: set[str] = set()
        with_port: set[Authority] = set()
        for index, entry in enumerate(api.allowed_hosts):
            authority = parse_authority(entry)
            if authority is None:
                raise ConfigError(
                    f"api.allowed_hosts[{index}]: {entry!r} is not a host name or address (host or host:port)"
                )
            if authority[1] is None:
                any_port.add(authority[0])
            else:
                with_port.add(authority)
        origins: set[tuple[str, Authority]] = set()
        for key, entries in (("allowed_origins", api.allowed_origins), ("cors_origins", api.cors_origins)):
            for index, entry in enumerate(entries):
                if entry.strip() == "*":
                    continue  # CORS may answer everyone; commanding the arm never is
                origin = parse_origin(entry)
                if origin is None:
                    raise ConfigError(
                        f"api.{key}[{index}]: {entry!r} is not an origin (http[s]://host[:port])"
                    )
                origins.add(origin)
        bind = None if api.host.strip().lower() in WILDCARD_BINDS else _bracketed(api.host.strip())
        return cls(
            bind_host=bind,
            hosts_any_port=frozenset(any_port),
            hosts_with_port=frozenset(with_port),
            origins=frozenset(a for _, a in origins),
            origin_schemes=frozenset(origins),
            tokens_required=not access.open,
        )

    def host_allowed(self, host: Authority, scope: dict[str, Any]) -> bool:
        name, port = host
        if name in self.hosts_any_port or host in self.hosts_with_port:
            return True
        server = scope.get("server")
        if not server or server[1] is None:
            return False
        local_name, local_port = _bracketed(str(server[0])), int(server[1])
        wanted_port = port if port is not None else _DEFAULT_PORT.get(str(scope.get("scheme")), 80)
        if wanted_port != local_port:
            return False
        # an address literal cannot be rebound: it names this machine, as the connection shows
        return name in LOOPBACK_NAMES or name == self.bind_host or name == local_name

    def origin_allowed(self, origin: str, host: Authority) -> bool:
        parsed = parse_origin(origin)
        if parsed is None:
            return False
        scheme, authority = parsed
        if (scheme, authority) in self.origin_schemes:
            return True
        # the request's own origin: the dashboard served by this host (the Host is checked already)
        name, port = host
        own_port = None if port == _DEFAULT_PORT[scheme] else port
        return authority == (name, own_port)


def _header(scope: dict[str, Any], name: bytes) -> str | None:
    values = [v for k, v in scope.get("headers", ()) if k == name]
    if len(values) != 1:
        return None if not values else "\x00"  # repeated: never matches anything
    return values[0].decode("latin-1")


def _query_token(scope: dict[str, Any]) -> str | None:
    query = scope.get("query_string", b"").decode("latin-1")
    values = parse_qs(query).get(TOKEN_QUERY_PARAM)
    return values[0] if values else None


def _needs_token(path: str) -> bool:
    return path.startswith(API_PREFIX + "/") or path == "/metrics"


def body_rule(method: str, path: str) -> tuple[int, frozenset[str] | None]:
    """(cap in bytes, the media types taken or None when the method has no body) of a route."""
    if method not in BODY_METHODS:
        return 0, None
    if path == AUDIO_PATH:
        return MAX_WAV_BYTES, WAV_TYPES
    return MAX_JSON_BYTES, JSON_TYPES


class EdgeGuard:
    """Pure ASGI middleware: every check above, before the app sees the request or reads its body."""

    def __init__(self, app: Any, *, rules: EdgeRules, access: Access, metrics: FeeddMetrics) -> None:
        self.app = app
        self.rules = rules
        self.access = access
        self.metrics = metrics
        self._refusal_log = RateLimitedLog(log, time.monotonic, LOG_EVERY_S)

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        refusal = self._check_source(scope)
        if refusal is not None:
            await self._refuse(scope, receive, send, refusal)
            return
        if kind == "websocket":
            await self.app(scope, receive, send)
            return
        refusal = self._check_request(scope)
        if refusal is not None:
            await self._refuse(scope, receive, send, refusal)
            return
        cap, _types = body_rule(scope["method"], scope["path"])
        if scope["method"] not in BODY_METHODS:
            await self.app(scope, receive, send)
            return
        try:
            body = await asyncio.wait_for(_read_capped(receive, cap), BODY_TIMEOUT_S)
        except ApiError as err:
            await self._refuse(scope, receive, send, err)
            return
        except TimeoutError:
            late = ApiError("request_timeout", f"the body did not arrive within {BODY_TIMEOUT_S:.0f} s")
            await self._refuse(scope, receive, send, late)
            return
        if body is None:
            return  # the client went away
        await self.app(scope, _replay(body, receive), send)

    # ------------------------------------------------------------------------------------------ checks

    def _check_source(self, scope: dict[str, Any]) -> ApiError | None:
        raw_host = _header(scope, b"host")
        host = parse_authority(raw_host) if raw_host else None
        if host is None or not self.rules.host_allowed(host, scope):
            return ApiError(
                "host_refused",
                f"this daemon does not answer to Host {raw_host!r}; add it to api.allowed_hosts if it is "
                "the name you reach it by",
            )
        origin = _header(scope, b"origin")
        websocket = scope["type"] == "websocket"
        if origin is not None:
            if not self.rules.origin_allowed(origin, host):
                return ApiError(
                    "origin_refused",
                    f"requests from pages of {origin!r} are refused (allow it in api.allowed_origins)",
                )
        elif websocket:
            client = scope.get("client")
            if not self.rules.tokens_required and not (client and is_loopback(str(client[0]))):
                return ApiError("origin_refused", "a WebSocket without Origin needs a token or loopback")
        else:
            site = _header(scope, b"sec-fetch-site")
            navigation = _header(scope, b"sec-fetch-mode") == "navigate" and scope["method"] in (
                "GET",
                "HEAD",
            )
            if site in ("cross-site", "same-site") and not navigation:
                return ApiError("origin_refused", f"a {site} request from a page is refused")
        if not self.rules.tokens_required and any(k in PROXY_HEADERS for k, _ in scope.get("headers", ())):
            return ApiError(
                "proxy_needs_tokens",
                "a request through a proxy reaches a daemon without tokens: set api.operator_tokens",
            )
        return None

    def _check_request(self, scope: dict[str, Any]) -> ApiError | None:
        method, path = scope["method"], scope["path"]
        if method != "OPTIONS" and _needs_token(path):  # a CORS preflight carries no token
            token = token_from(_header(scope, b"authorization"), _query_token(scope))
            if self.access.role_of(token) is Role.NONE:
                return ApiError(
                    "unauthorized", "a token is required: Authorization: Bearer <token> or ?token="
                )
        cap, types = body_rule(method, path)
        if types is not None:
            raw = _header(scope, b"content-type")
            media = (raw or "").split(";", 1)[0].strip().lower()
            if media not in types:
                wanted = " or ".join(sorted(types))
                got = f"Content-Type {raw!r}" if raw else "no Content-Type"
                return ApiError(
                    "unsupported_media_type",
                    f"{method} {path} takes {wanted} (send the header even with no body); got {got}",
                )
        length_text = _header(scope, b"content-length")
        if length_text is not None:
            length = int(length_text) if length_text.isdigit() else -1
            if length > cap or length < 0:
                return ApiError(
                    "body_too_large",
                    f"{method} {path} takes a body of at most {cap} bytes, not {length_text}",
                )
        return None

    # ------------------------------------------------------------------------------------------ answers

    async def _refuse(self, scope: dict[str, Any], receive: Any, send: Any, err: ApiError) -> None:
        self.metrics.api_refusals.labels(err.code).inc()
        client = scope.get("client")
        self._refusal_log.log(
            logging.WARNING,
            err.code,
            "refused %s %s from %s: %s (%s); further %s refusals are counted in "
            "feedd_api_refusals_total, logged at most every %.0f s",
            scope.get("method", "WS"), scope.get("path"), client[0] if client else "?",
            err.code, err.message, err.code, LOG_EVERY_S,
        )  # fmt: skip
        if scope["type"] == "websocket":
            await _refuse_websocket(receive, send, err)
            return
        body = json.dumps(err.body()).encode()
        headers = [
            (b"content-type", b"application/json"),
            (b"content-length", str(len(body)).encode()),
            (b"x-content-type-options", b"nosniff"),
            (b"cache-control", b"no-store"),
            (b"connection", b"close"),  # the body is left unread: stop the upload
        ]
        if err.status == 401:
            headers.append((b"www-authenticate", b"Bearer"))
        await send({"type": "http.response.start", "status": err.status, "headers": headers})
        await send({"type": "http.response.body", "body": body})


async def _refuse_websocket(receive: Any, send: Any, err: ApiError) -> None:
    # Accept, say why, close: a browser never sees the HTTP status of a refused handshake.
    message = await receive()
    if message["type"] != "websocket.connect":
        return
    await send({"type": "websocket.accept"})
    await send({"type": "websocket.send", "text": json.dumps(ws_error_frame(err))})
    await send({"type": "websocket.close", "code": CLOSE_REFUSED, "reason": err.code})


async def _read_capped(receive: Any, cap: int) -> bytes | None:
    """The body, read only up to ``cap`` bytes (413 past it); None if the client went away."""
    chunks: list[bytes] = []
    size = 0
    while True:
        message = await receive()
        if message["type"] == "http.disconnect":
            return None
        chunk = message.get("body", b"")
        size += len(chunk)
        if size > cap:
            raise ApiError("body_too_large", f"the body is larger than the {cap} bytes this route takes")
        chunks.append(chunk)
        if not message.get("more_body", False):
            return b"".join(chunks)


def _replay(body: bytes, receive: Any) -> Any:
    """A receive that gives the body already read, then passes on (disconnects, for streams)."""
    sent = False

    async def replay() -> dict[str, Any]:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        message: dict[str, Any] = await receive()
        return message

    return replay


# ---------------------------------------------------------------------------------------------- server


class GuardedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol with a deadline on every request head.

    uvicorn times out only an idle kept-alive connection, and any byte re-arms that timer, so a client
    that trickles a header a byte at a time (slowloris) is held forever. Here the head must be complete
    within ``HEAD_TIMEOUT_S`` of the connection or of the previous response, however it trickles.
    """

    head_timeout_s = HEAD_TIMEOUT_S

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._head_deadline: asyncio.TimerHandle | None = None
        self._arm_head_deadline()

    def _arm_head_deadline(self) -> None:
        self._cancel_head_deadline()
        self._head_deadline = self.loop.call_later(self.head_timeout_s, self._head_timed_out)

    def _cancel_head_deadline(self) -> None:
        deadline = getattr(self, "_head_deadline", None)
        if deadline is not None:
            deadline.cancel()
            self._head_deadline = None

    def _head_timed_out(self) -> None:
        self._head_deadline = None
        if not self.transport.is_closing():
            with contextlib.suppress(h11.LocalProtocolError):
                self.conn.send(h11.ConnectionClosed())
            self.transport.close()

    def handle_events(self) -> None:
        before = self.scope
        super().handle_events()
        if self.scope is not before:  # a request head was parsed (or the connection was upgraded)
            self._cancel_head_deadline()

    def on_response_complete(self) -> None:
        self._arm_head_deadline()  # before super(): it may parse a pipelined head, which cancels it
        super().on_response_complete()

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_head_deadline()
        super().connection_lost(exc)


def server_options() -> dict[str, Any]:
    """uvicorn.Config options for the limits above."""
    return {
        "http": GuardedH11Protocol,
        "h11_max_incomplete_event_size": MAX_HEAD_BYTES,
        "timeout_keep_alive": KEEP_ALIVE_S,
        "ws_max_size": WS_MAX_MESSAGE_BYTES,
        # No limit_concurrency: past it uvicorn answers 503 to everyone, the e-stop included. Slow
        # connections are dropped by the head deadline instead.
    }


def document_edge(openapi: dict[str, Any], error_schema_ref: str = "#/components/schemas/ErrorOut") -> None:
    """Add the edge's answers to every operation of an OpenAPI schema (in place)."""
    content = {"application/json": {"schema": {"$ref": error_schema_ref}}}
    texts = {
        "403": "Refused: a foreign Origin or Host (origin_refused, host_refused), or the token's role",
        "408": "The body did not arrive in time (request_timeout)",
        "413": "The body is larger than this route takes (body_too_large)",
        "415": "Not the Content-Type this route takes (unsupported_media_type)",
    }
    for path, operations in openapi.get("paths", {}).items():
        for method, operation in operations.items():
            if not isinstance(operation, dict) or "responses" not in operation:
                continue
            statuses: Iterable[str] = ("403", "413")
            if method.upper() in BODY_METHODS:
                statuses = ("403", "408", "413", "415")
            if path.startswith(API_PREFIX) or path == "/metrics":
                operation["responses"].setdefault(
                    "401", {"description": "No token, or an unknown one", "content": content}
                )
            for status in statuses:
                operation["responses"].setdefault(status, {"description": texts[status], "content": content})
