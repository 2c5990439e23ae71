"""Who may do what: tokens with two roles, checked the same way on REST and the WebSocket.

With no tokens configured the API only binds to loopback, and everyone local is operator (a person at
the robot's own machine). Once any token is configured every request needs one, loopback included.
A viewer reads (status, camera, log, metrics); an operator also commands and changes settings.
E-stop is the one command a viewer may send: whoever sees the robot about to hurt someone must be
able to stop it.
"""

from __future__ import annotations

import hmac
from dataclasses import dataclass
from enum import IntEnum

from api.errors import ApiError
from feedd.config import ApiConfig
from feedd.config_problems import is_loopback_host
from feedd.errors import ConfigError

TOKEN_QUERY_PARAM = "token"  # browsers cannot set headers on a WebSocket or an <img> stream


class Role(IntEnum):
    NONE = 0
    VIEWER = 1
    OPERATOR = 2


# One rule for "only this machine can reach it", shared with the config's checks.
is_loopback = is_loopback_host


def check_bind(api: ApiConfig) -> None:
    """Refuse a bind others can reach without tokens; the message says how to fix it."""
    if is_loopback(api.host) or api.viewer_tokens or api.operator_tokens:
        return
    raise ConfigError(
        f"api.host: refusing to listen on {api.host!r} without tokens: anyone who can reach this "
        "address could move the arm. Set api.operator_tokens (and api.viewer_tokens), e.g. "
        "FEEDD_API__OPERATOR_TOKENS='[\"<a long random secret>\"]', or bind to 127.0.0.1."
    )


@dataclass(frozen=True)
class Access:
    operator_tokens: tuple[str, ...]
    viewer_tokens: tuple[str, ...]

    @classmethod
    def from_config(cls, api: ApiConfig) -> Access:
        return cls(operator_tokens=tuple(api.operator_tokens), viewer_tokens=tuple(api.viewer_tokens))

    @property
    def open(self) -> bool:
        """No tokens configured: the loopback-only case where everyone is operator."""
        return not self.operator_tokens and not self.viewer_tokens

    def role_of(self, token: str | None) -> Role:
        if self.open:
            return Role.OPERATOR
        if not token:
            return Role.NONE
        # compare_digest against every token, so the time taken does not say which one nearly matched
        operator = any(hmac.compare_digest(token.encode(), t.encode()) for t in self.operator_tokens)
        viewer = any(hmac.compare_digest(token.encode(), t.encode()) for t in self.viewer_tokens)
        if operator:
            return Role.OPERATOR
        return Role.VIEWER if viewer else Role.NONE

    def require(self, token: str | None, needed: Role) -> Role:
        role = self.role_of(token)
        if role is Role.NONE:
            raise ApiError("unauthorized", "a token is required: Authorization: Bearer <token> or ?token=")
        if role < needed:
            raise ApiError("forbidden", f"this needs the {needed.name.lower()} role; the token is a viewer's")
        return role


def token_from(authorization: str | None, query_token: str | None) -> str | None:
    """The token of a request: ``Authorization: Bearer <token>``, else the ``token`` query parameter."""
    if authorization:
        scheme, _, value = authorization.partition(" ")
        if scheme.lower() == "bearer" and value.strip():
            return value.strip()
    return query_token or None
