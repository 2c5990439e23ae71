"""The event bus: every state change, motion progress, perception result, bite and fault.

The WebSocket, the store, the metrics and the log subscribe here; the dashboard shows nothing that did
not come through the bus. Publishing never blocks and never waits on a subscriber: a slow queue
subscriber loses its oldest *telemetry* events first and never a state change; when its queue holds
only events it must not lose, it is closed (the WebSocket then reconnects and gets a fresh snapshot).
"""

from __future__ import annotations

import asyncio
import collections
import itertools
import logging
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

log = logging.getLogger(__name__)


class EventKind(StrEnum):
    STATE = "state"  # the machine changed state
    COMMAND = "command"  # a command was taken or refused
    MOTION = "motion"  # progress of the current motion
    PERCEPTION = "perception"  # a spoon check or mouth estimate
    SCOOP = "scoop"  # a scoop finished (with its check)
    BITE = "bite"  # a bite was taken (or timed out)
    MEAL = "meal"  # a meal started or ended
    SIP = "sip"  # a sip: tilt, millilitres (the sim's truth: drunk and spilled)
    HANDOVER = "handover"  # an object handed over (or not), with its source command
    TOOL = "tool"  # the gripper took or put down a tool (spoon, cup, object)
    FAULT = "fault"
    SETTINGS = "settings"
    INPUT = "input"  # an input adapter's health or a refused packet
    SPEECH = "speech"  # a recognition result: words, confidence, decision and why (or a confirmation)
    HEARTBEAT = "heartbeat"


# Telemetry may be dropped for a slow subscriber; everything else may not.
TELEMETRY = frozenset({EventKind.MOTION, EventKind.PERCEPTION, EventKind.HEARTBEAT, EventKind.INPUT})

_seq = itertools.count(1)


@dataclass(frozen=True)
class Event:
    kind: EventKind
    data: dict[str, Any]
    stamp: float  # clock time
    seq: int = field(default_factory=lambda: next(_seq))

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind.value, "seq": self.seq, "stamp": self.stamp, "data": self.data}


class Subscription:
    """A bounded queue of events for one async consumer."""

    def __init__(self, bus: EventBus, maxsize: int) -> None:
        self._bus = bus
        self._maxsize = maxsize
        self._queue: collections.deque[Event] = collections.deque()
        self._ready = asyncio.Event()
        self.dropped = 0
        self.closed = False

    def _offer(self, event: Event) -> None:
        if self.closed:
            return
        if len(self._queue) >= self._maxsize:
            victim = next((e for e in self._queue if e.kind in TELEMETRY), None)
            if victim is not None:
                self._queue.remove(victim)
                self.dropped += 1
            elif event.kind in TELEMETRY:
                self.dropped += 1
                return
            else:
                log.warning("event subscriber overflowed with state events; closing it")
                self.close()
                return
        self._queue.append(event)
        self._ready.set()

    def close(self) -> None:
        self.closed = True
        self._bus._unsubscribe(self)
        self._ready.set()

    async def get(self) -> Event | None:
        """The next event, or None once the subscription is closed and drained."""
        while not self._queue:
            if self.closed:
                return None
            self._ready.clear()
            await self._ready.wait()
        return self._queue.popleft()

    def __aiter__(self) -> AsyncIterator[Event]:
        return self._iter()

    async def _iter(self) -> AsyncIterator[Event]:
        while (event := await self.get()) is not None:
            yield event


class EventBus:
    def __init__(self, clock_now: Callable[[], float]) -> None:
        self._now = clock_now
        self._listeners: list[Callable[[Event], None]] = []
        self._subscriptions: list[Subscription] = []
        self.last: dict[EventKind, Event] = {}

    def publish(self, kind: EventKind, **data: Any) -> Event:
        event = Event(kind=kind, data=data, stamp=self._now())
        self.last[kind] = event
        for listener in list(self._listeners):
            try:
                listener(event)
            except Exception:  # a broken listener must not break the controller
                log.exception("event listener failed on %s", kind)
        for sub in list(self._subscriptions):
            sub._offer(event)
        return event

    def listen(self, listener: Callable[[Event], None]) -> Callable[[], None]:
        """A synchronous listener (store, metrics): must be quick and must not block."""
        self._listeners.append(listener)
        return lambda: self._listeners.remove(listener)

    def subscribe(self, maxsize: int = 256) -> Subscription:
        sub = Subscription(self, maxsize)
        self._subscriptions.append(sub)
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        if sub in self._subscriptions:
            self._subscriptions.remove(sub)
