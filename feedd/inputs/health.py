"""What every input adapter reports: listening, last packet, counts accepted and refused by reason.

Refusals are counted one by one but published and logged at most once per reason and interval, so a
flood of garbage shows up as a growing count rather than as a flood of events and log lines.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable
from typing import Any

from feedd.commands import CommandResult
from feedd.events import EventBus, EventKind

log = logging.getLogger("feedd.inputs")


class InputHealth:
    def __init__(
        self, name: str, bus: EventBus, now: Callable[[], float], *, event_interval_s: float = 1.0
    ) -> None:
        self.name = name
        self._bus = bus
        self._now = now
        self._event_interval_s = event_interval_s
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
        self._last_refusal_report: dict[str, float] = {}

    @property
    def refused(self) -> int:
        return sum(self.refused_by_reason.values())

    def packet(self) -> None:
        self.received += 1
        self.last_packet = self._now()

    def refuse(self, reason: str, detail: str = "") -> None:
        self.refused_by_reason[reason] += 1
        now = self._now()
        last = self._last_refusal_report.get(reason)
        if last is not None and now - last < self._event_interval_s:
            return
        self._last_refusal_report[reason] = now
        log.warning(
            "%s refused (%s): %s [%d so far]", self.name, reason, detail, self.refused_by_reason[reason]
        )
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
        """Audit: every command is logged with its source and what the router made of it."""
        if result.accepted:
            self.commands_taken += 1
        else:
            self.commands_refused += 1
        log.info(
            "%s command %s from %s %s: %s -> %s %s",
            self.name,
            result.command.kind.value,
            result.command.source.value,
            "taken" if result.accepted else "refused",
            result.state_before,
            result.state_after,
            result.reason,
        )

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
