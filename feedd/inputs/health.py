"""What every input adapter reports: listening, last packet, counts accepted and refused by reason.

Refusals are counted one by one but published and logged at most once per reason and interval, so a
flood of garbage shows up as a growing count rather than as a flood of events and log lines; each line
says how many were not shown since the last one. Commands the router refuses (a valid "cancel" sent
500 times a second while idle) are logged the same way, per command and refusal code.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable
from typing import Any

from feedd.commands import CommandResult
from feedd.events import EventBus, EventKind

log = logging.getLogger("feedd.inputs")


class RateLimitedLog:
    """At most one line per key and interval; the next line says how many were held back meanwhile."""

    def __init__(self, logger: logging.Logger, now: Callable[[], float], interval_s: float) -> None:
        self._log = logger
        self._now = now
        self._interval_s = interval_s
        self._last: dict[str, float] = {}
        self.suppressed: Counter[str] = Counter()

    def due(self, key: str) -> int | None:
        """None when a line for ``key`` was written less than the interval ago (it is counted as held
        back); otherwise the number held back since the last line, and the interval starts again."""
        now = self._now()
        last = self._last.get(key)
        if last is not None and 0.0 <= now - last < self._interval_s:
            self.suppressed[key] += 1
            return None
        self._last[key] = now
        return self.suppressed.pop(key, 0)

    def log(self, level: int, key: str, message: str, *args: object) -> bool:
        held_back = self.due(key)
        if held_back is None:
            return False
        if held_back:
            message += " (%d more not logged since the last line)"
            args = (*args, held_back)
        self._log.log(level, message, *args)
        return True


class InputHealth:
    def __init__(
        self, name: str, bus: EventBus, now: Callable[[], float], *, event_interval_s: float = 1.0
    ) -> None:
        self.name = name
        self._bus = bus
        self._now = now
        self.listening = False
        self.detail = ""
        self.last_packet: float | None = None
        self.last_accepted: float | None = None
        self.received = 0
        self.accepted = 0
        self.pending = 0  # valid packets still waiting for confirmation (k of n)
        self.refused_by_reason: Counter[str] = Counter()
        self.commands_taken = 0
        self.commands_refused = 0
        self._refusal_log = RateLimitedLog(log, now, event_interval_s)
        self._routed_log = RateLimitedLog(log, now, event_interval_s)

    @property
    def refused(self) -> int:
        return sum(self.refused_by_reason.values())

    def packet(self) -> None:
        self.received += 1
        self.last_packet = self._now()

    def refuse(self, reason: str, detail: str = "") -> None:
        self.refused_by_reason[reason] += 1
        # One gate for the log line and the event: a flood costs a counter increment per packet.
        if not self._refusal_log.log(
            logging.WARNING,
            reason,
            "%s refused (%s): %s [%d so far]",
            self.name,
            reason,
            detail[:200],
            self.refused_by_reason[reason],
        ):
            return
        self._bus.publish(
            EventKind.INPUT,
            input=self.name,
            event="refused",
            reason=reason,
            detail=detail,
            refused=self.refused,
            refused_by_reason=dict(self.refused_by_reason),
        )

    def accept(self, command: str, **details: Any) -> None:
        self.accepted += 1
        self.last_accepted = self._now()
        self._bus.publish(
            EventKind.INPUT,
            input=self.name,
            event="accepted",
            command=command,
            accepted=self.accepted,
            **details,
        )

    def routed(self, result: CommandResult) -> None:
        """Audit: every command taken is logged with its source and what the router made of it; refused
        ones once per command, code and interval (with the count held back)."""
        args = (
            self.name,
            result.command.kind.value,
            result.command.source.value,
            result.state_before,
            result.state_after,
            result.reason,
        )
        if result.accepted:
            self.commands_taken += 1
            log.info("%s command %s from %s taken: %s -> %s %s", *args)
            return
        self.commands_refused += 1
        key = f"{result.command.kind.value}:{result.code}"
        self._routed_log.log(logging.INFO, key, "%s command %s from %s refused: %s -> %s %s", *args)

    def set_listening(self, listening: bool, detail: str = "") -> None:
        self.listening = listening
        self.detail = detail
        self.publish()

    def publish(self) -> None:
        self._bus.publish(EventKind.INPUT, event="health", **self.as_dict())

    def as_dict(self) -> dict[str, Any]:
        return {
            "input": self.name,
            "listening": self.listening,
            "detail": self.detail,
            "last_packet": self.last_packet,
            "last_accepted": self.last_accepted,
            "received": self.received,
            "accepted": self.accepted,
            "pending": self.pending,
            "refused": self.refused,
            "refused_by_reason": dict(self.refused_by_reason),
            "commands_taken": self.commands_taken,
            "commands_refused": self.commands_refused,
        }
