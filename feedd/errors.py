"""One error hierarchy for feedd. Each error has a stable ``code`` a UI can key on and the HTTP status
it maps to; api/ maps them to responses and WebSocket error frames in one place."""

from __future__ import annotations


class FeeddError(Exception):
    code = "error"
    http_status = 500

    def __init__(self, message: str, *, code: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        if code is not None:
            self.code = code


class ConfigError(FeeddError):
    """A config file, override or setting is invalid. The message names the key path."""

    code = "config_invalid"
    http_status = 422


class CommandRefused(FeeddError):
    """The current state does not take this command. ``reason`` says why in words for a person."""

    code = "command_refused"
    http_status = 409


class MotionLocked(FeeddError):
    """Settings change only while the robot is not moving."""

    code = "robot_moving"
    http_status = 409


class NotFound(FeeddError):
    code = "not_found"
    http_status = 404


class BadInput(FeeddError):
    """A malformed packet, transcript or request body."""

    code = "bad_input"
    http_status = 422


class SafetyFault(FeeddError):
    """A safety check stopped a motion (workspace, speed, stale perception, driver fault)."""

    code = "safety_fault"
    http_status = 409
