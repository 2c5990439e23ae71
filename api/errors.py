"""The one place where feedd's errors become HTTP responses and WebSocket error frames.

Every error the API answers has the same body, ``{"code", "message", "status", ...}``, with a stable
``code`` a UI keys on. The HTTP status comes from the error hierarchy (``FeeddError.http_status``);
codes that are not error classes (a refused command's ``not_available``, the API's own) are listed
here.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from feedd.commands import CommandResult
from feedd.errors import FeeddError

log = logging.getLogger(__name__)

# Codes that have no error class of their own in feedd.errors.
_EXTRA_STATUS: dict[str, int] = {
    "not_available": 409,  # a command of a flow this robot does not have
    "unknown_command": 422,
    "unauthorized": 401,
    "forbidden": 403,
    "no_frame": 503,  # the camera has not produced a frame yet
    "method_not_allowed": 405,
    # refused at the edge (api/edge.py), before any route or body parsing
    "origin_refused": 403,  # a page of another origin (or a cross-site request without Origin)
    "host_refused": 403,  # a Host the daemon does not answer to (DNS rebinding)
    "proxy_needs_tokens": 403,  # a proxied request while no tokens are configured
    "body_too_large": 413,
    "unsupported_media_type": 415,
    "request_timeout": 408,  # the body did not arrive in time
    "internal_error": 500,
}
_HTTP_CODES = {401: "unauthorized", 403: "forbidden", 404: "not_found", 405: "method_not_allowed"}


def _hierarchy_status() -> dict[str, int]:
    table: dict[str, int] = {}
    pending: list[type[FeeddError]] = [FeeddError]
    while pending:
        cls = pending.pop()
        table.setdefault(cls.code, cls.http_status)
        pending.extend(cls.__subclasses__())
    return table


def status_for(code: str, default: int = 409) -> int:
    """The HTTP status of an error code. A refused command with an unlisted code is a conflict (409)."""
    found = _EXTRA_STATUS.get(code)
    if found is None:
        found = _hierarchy_status().get(code)
    return default if found is None or code == FeeddError.code else found


class ApiError(Exception):
    """An error answer: raised by routes and the WebSocket alike, rendered by ``error_body``."""

    def __init__(
        self,
        code: str,
        message: str,
        *,
        status: int | None = None,
        details: list[dict[str, Any]] | None = None,
        result: CommandResult | None = None,
    ) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.status = status if status is not None else status_for(code)
        self.details = details
        self.result = result

    @classmethod
    def from_feedd(cls, err: FeeddError) -> ApiError:
        return cls(err.code, err.message, status=status_for(err.code, default=err.http_status))

    @classmethod
    def refused(cls, result: CommandResult) -> ApiError:
        return cls(result.code, result.reason or "refused", result=result)

    def body(self) -> dict[str, Any]:
        body: dict[str, Any] = {"code": self.code, "message": self.message, "status": self.status}
        if self.details is not None:
            body["details"] = self.details
        if self.result is not None:
            body["result"] = self.result.as_dict()
        return body


def validation_details(errors: Any) -> list[dict[str, Any]]:
    """Pydantic's error list, reduced to what a client can show: where, and what is wrong."""
    out = []
    for e in errors:
        loc = [str(p) for p in e.get("loc", ())]
        out.append({"loc": loc, "message": str(e.get("msg", "")), "type": str(e.get("type", ""))})
    return out


def bad_input(errors: Any, message: str = "the request is not valid") -> ApiError:
    details = validation_details(errors)
    if details:
        first = details[0]
        where = ".".join(p for p in first["loc"] if p != "body") or "body"
        message = f"{where}: {first['message']}" + (
            f" (and {len(details) - 1} more)" if len(details) > 1 else ""
        )
    return ApiError("bad_input", message, status=422, details=details)


def ws_error_frame(err: ApiError, ref: Any = None) -> dict[str, Any]:
    frame: dict[str, Any] = {"type": "error", **err.body()}
    if ref is not None:
        frame["ref"] = ref
    return frame


def install_error_handlers(app: FastAPI) -> None:
    async def on_api_error(_request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, ApiError)
        headers = {"WWW-Authenticate": "Bearer"} if exc.status == 401 else None
        return JSONResponse(exc.body(), status_code=exc.status, headers=headers)

    async def on_feedd_error(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, FeeddError)
        return await on_api_error(request, ApiError.from_feedd(exc))

    async def on_validation(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, RequestValidationError)
        return await on_api_error(request, bad_input(exc.errors()))

    async def on_http(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, StarletteHTTPException)
        detail = exc.detail if isinstance(exc.detail, str) else "request failed"
        if exc.status_code == 400:  # a body that is not JSON at all: a bad body, like any other (422)
            return await on_api_error(request, ApiError("bad_input", detail, status=422))
        code = _HTTP_CODES.get(exc.status_code, "http_error")
        response = await on_api_error(request, ApiError(code, detail, status=exc.status_code))
        if exc.headers:
            response.headers.update(exc.headers)
        return response

    async def on_unexpected(_request: Request, exc: Exception) -> JSONResponse:
        log.exception("internal error in the API", exc_info=exc)
        err = ApiError("internal_error", "internal error: see the daemon's log", status=500)
        return JSONResponse(err.body(), status_code=500)

    app.add_exception_handler(ApiError, on_api_error)
    app.add_exception_handler(FeeddError, on_feedd_error)
    app.add_exception_handler(RequestValidationError, on_validation)
    app.add_exception_handler(StarletteHTTPException, on_http)
    app.add_exception_handler(Exception, on_unexpected)


def error_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries for the error statuses a route can answer."""
    from api.models import ErrorOut

    text = {
        401: "No token, or an unknown one",
        403: "The token's role may not do this, or a foreign Origin or Host (origin_refused, host_refused)",
        408: "The body did not arrive in time",
        413: "The body is larger than this route takes",
        415: "The Content-Type is not the one this route takes",
        404: "Not found",
        409: "Refused in the current state (the body says why, with a stable code)",
        422: "The request is not valid (the body names the field)",
        503: "Not available yet",
    }
    out: dict[int | str, dict[str, Any]] = {}
    for s in statuses:
        out[s] = {"model": ErrorOut, "description": text.get(s, "Error")}
    return out
