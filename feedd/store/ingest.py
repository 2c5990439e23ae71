"""Turning one published event into rows: always the raw event, then its typed row if it is well formed.

Runs on the writer thread only. A malformed payload (a wrong type, an unknown action) never stops the
writer: the event is kept as raw JSON with the reason in ``events.error`` and the problem is logged.
"""

from __future__ import annotations

import json
import logging
import numbers
import sqlite3
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum
from typing import Any

from feedd.events import TELEMETRY, Event, EventKind
from feedd.store.results import BadResult, write_result

log = logging.getLogger(__name__)

INTERRUPTED_CODE = "meal_interrupted"
# Kept in the events table only: the machine's own changes, not results. Meals, commands, faults and
# recognitions have their own tables; every other kind is a flow's result (results.py).
EVENTS_ONLY = frozenset({EventKind.STATE, EventKind.SETTINGS, *TELEMETRY})


class MalformedEvent(ValueError):
    """An event payload the typed tables cannot hold; the raw event is stored regardless."""


@dataclass(frozen=True)
class QueuedEvent:
    event: Event
    wall_time: float  # taken when the listener saw the event, not when the writer got to it


def _json_default(value: Any) -> Any:
    # numpy scalars and arrays reach the bus from vision code; anything else is kept as its repr.
    if isinstance(value, Enum):
        return value.value
    tolist = getattr(value, "tolist", None)
    if callable(tolist):
        return tolist()
    if isinstance(value, set | frozenset):
        return sorted(value, key=repr)
    return repr(value)


def _encode_cell(value: Any) -> str:
    """A nested field as the JSON text of its column (numpy arrays as lists); NaN is refused."""
    try:
        return json.dumps(value, default=_json_default, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise BadResult(f"not storable as JSON: {err}") from None


def encode_json(value: Any) -> str:
    try:
        return json.dumps(value, default=_json_default)
    except (TypeError, ValueError) as err:  # e.g. a circular reference
        return json.dumps({"unencodable": repr(value), "error": str(err)})


def _opt_str(data: Mapping[str, Any], key: str) -> str | None:
    value = data.get(key)
    if value is None or isinstance(value, str):
        return value
    raise MalformedEvent(f"{key} must be a string, not {type(value).__name__}")


def _req_str(data: Mapping[str, Any], key: str) -> str:
    value = _opt_str(data, key)
    if not value:
        raise MalformedEvent(f"{key} is required")
    return value


def _opt_float(data: Mapping[str, Any], key: str) -> float | None:
    value = data.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise MalformedEvent(f"{key} must be a number, not {type(value).__name__}")
    return float(value)


def _opt_bool(data: Mapping[str, Any], key: str) -> bool | None:
    value = data.get(key)
    if value is None:
        return None
    dtype = getattr(value, "dtype", None)  # numpy's bool scalar is not a bool
    if isinstance(value, bool) or (
        dtype is not None and dtype.kind == "b" and getattr(value, "ndim", 1) == 0
    ):
        return bool(value)
    raise MalformedEvent(f"{key} must be true or false, not {type(value).__name__}")


def open_meal_id(conn: sqlite3.Connection) -> str | None:
    """The meal in progress: events without a meal_id of their own (commands, faults) belong to it."""
    row = conn.execute(
        "SELECT id FROM meals WHERE status = 'open' ORDER BY started_wall DESC, rowid DESC LIMIT 1"
    ).fetchone()
    return None if row is None else str(row[0])


def mark_interrupted(
    conn: sqlite3.Connection, meal_id: str, *, why: str, stamp: float | None, wall_time: float
) -> None:
    conn.execute(
        "UPDATE meals SET status = 'interrupted', end_reason = ? WHERE id = ? AND status = 'open'",
        (why, meal_id),
    )
    conn.execute(
        "INSERT INTO faults (event_id, meal_id, code, message, state, stamp, wall_time)"
        " VALUES (NULL, ?, ?, ?, NULL, ?, ?)",
        (meal_id, INTERRUPTED_CODE, why, stamp, wall_time),
    )


REFUSAL_STORE_INTERVAL_S = 1.0  # wall s; a storage budget, not meal logic


class RefusalThrottle:
    """Stores one refused command per (source, command, code) and second; the repeats in between are
    counted, and the next stored row says how many (``repeats_not_stored``). A flood of valid but
    refused datagrams ("cancel" while idle, 500 a second) would otherwise write two rows per packet."""

    def __init__(self, interval_s: float = REFUSAL_STORE_INTERVAL_S) -> None:
        self._interval_s = interval_s
        self._last: dict[tuple[str, str, str], float] = {}
        self._held: dict[tuple[str, str, str], int] = {}
        self.not_stored = 0

    def admit(self, event: Event, data: Mapping[str, Any], wall: float) -> Mapping[str, Any] | None:
        """``data`` to store (with the count held back since the last row), or None to skip it."""
        if event.kind is not EventKind.COMMAND or data.get("accepted") is not False:
            return data
        key = (str(data.get("source")), str(data.get("command")), str(data.get("code")))
        last = self._last.get(key)
        if last is not None and 0.0 <= wall - last < self._interval_s:
            self._held[key] = self._held.get(key, 0) + 1
            self.not_stored += 1
            return None
        self._last[key] = wall
        held = self._held.pop(key, 0)
        return {**data, "repeats_not_stored": held} if held else data


class EventIngest:
    """Writes events into an open transaction of the writer's connection."""

    def __init__(self, conn: sqlite3.Connection) -> None:
        self._conn = conn
        self.malformed = 0
        self.refusals = RefusalThrottle()

    def write(self, queued: QueuedEvent) -> None:
        event, wall = queued.event, queued.wall_time
        data: Mapping[str, Any] = event.data if isinstance(event.data, Mapping) else {"value": event.data}
        admitted = self.refusals.admit(event, data, wall)
        if admitted is None:
            return
        data = admitted
        own_meal = data.get("meal_id")
        meal_id = own_meal if isinstance(own_meal, str) and own_meal else open_meal_id(self._conn)
        cursor = self._conn.execute(
            "INSERT INTO events (kind, seq, stamp, wall_time, meal_id, data) VALUES (?, ?, ?, ?, ?, ?)",
            (str(event.kind), event.seq, event.stamp, wall, meal_id, encode_json(dict(data))),
        )
        event_id = int(cursor.lastrowid or 0)
        self._conn.execute("SAVEPOINT typed_row")
        try:
            self._write_typed(event, data, event_id, meal_id, wall)
            if meal_id is not None:
                self._conn.execute(
                    "UPDATE meals SET last_stamp = ?, last_wall = ? WHERE id = ? AND status = 'open'",
                    (event.stamp, wall, meal_id),
                )
        except (MalformedEvent, BadResult, sqlite3.IntegrityError, sqlite3.InterfaceError) as err:
            self._reject(event, event_id, str(err))
        except sqlite3.OperationalError:
            raise  # the database itself is in trouble (disk full, I/O): the writer retries the batch
        except Exception as err:
            log.exception("bug while storing %s event seq %s", event.kind, event.seq)
            self._reject(event, event_id, f"{type(err).__name__}: {err}")
        else:
            self._conn.execute("RELEASE typed_row")

    def _reject(self, event: Event, event_id: int, why: str) -> None:
        self.malformed += 1
        log.warning("meal log kept %s event seq %s as raw JSON only: %s", event.kind, event.seq, why)
        self._conn.execute("ROLLBACK TO typed_row")
        self._conn.execute("RELEASE typed_row")
        self._conn.execute("UPDATE events SET error = ? WHERE id = ?", (why, event_id))

    def _write_typed(
        self, event: Event, data: Mapping[str, Any], event_id: int, meal_id: str | None, wall: float
    ) -> None:
        match event.kind:
            case EventKind.MEAL:
                self._meal(event, data, event_id, wall)
            case EventKind.COMMAND:
                self._command(event, data, event_id, meal_id, wall)
            case EventKind.FAULT:
                self._fault(event, data, event_id, meal_id, wall)
            case EventKind.SPEECH:
                self._recognition(event, data, event_id, meal_id, wall)
            case kind if kind in EVENTS_ONLY:
                pass
            case _:  # a result of a flow (scoop, bite, sip, hand-over, tool change, or a new kind)
                write_result(
                    self._conn,
                    str(event.kind),
                    data,
                    event_id=event_id,
                    meal_id=meal_id,
                    stamp=event.stamp,
                    wall=wall,
                    encode=_encode_cell,
                )

    def _meal(self, event: Event, data: Mapping[str, Any], event_id: int, wall: float) -> None:
        action = _req_str(data, "action")
        meal_id = _req_str(data, "meal_id")
        food, autonomy, reason = _opt_str(data, "food"), _opt_str(data, "autonomy"), _opt_str(data, "reason")
        status_row = self._conn.execute("SELECT status FROM meals WHERE id = ?", (meal_id,)).fetchone()
        if action == "started":
            if status_row is not None:
                raise MalformedEvent(f"meal {meal_id} started twice")
            previous = open_meal_id(self._conn)
            if previous is not None:
                mark_interrupted(
                    self._conn,
                    previous,
                    why=f"meal {meal_id} started before this one ended",
                    stamp=event.stamp,
                    wall_time=wall,
                )
            self._conn.execute(
                "INSERT INTO meals (id, status, food, autonomy, start_reason, started_stamp, started_wall,"
                " last_stamp, last_wall, event_id) VALUES (?, 'open', ?, ?, ?, ?, ?, ?, ?, ?)",
                (meal_id, food, autonomy, reason, event.stamp, wall, event.stamp, wall, event_id),
            )
        elif action == "ended":
            if status_row is None:
                raise MalformedEvent(f"meal {meal_id} ended but never started")
            if status_row[0] != "open":
                raise MalformedEvent(f"meal {meal_id} ended but it is {status_row[0]}")
            self._conn.execute(
                "UPDATE meals SET status = 'ended', end_reason = ?, ended_stamp = ?, ended_wall = ?,"
                " food = coalesce(food, ?), autonomy = coalesce(autonomy, ?) WHERE id = ?",
                (reason, event.stamp, wall, food, autonomy, meal_id),
            )
        elif action == "resumed":
            # An interrupted meal reopened after a restart: same id, its bites count on. The clock
            # restarted with the daemon, so shift the start to keep duration = time the meal ran.
            if status_row is None:
                raise MalformedEvent(f"meal {meal_id} resumed but never started")
            if status_row[0] != "interrupted":
                raise MalformedEvent(f"meal {meal_id} resumed but it is {status_row[0]}")
            previous = open_meal_id(self._conn)
            if previous is not None:
                mark_interrupted(
                    self._conn, previous, why=f"meal {meal_id} resumed", stamp=event.stamp, wall_time=wall
                )
            self._conn.execute(
                "UPDATE meals SET status = 'open', end_reason = NULL,"
                " started_stamp = ? - (coalesce(last_stamp, started_stamp) - started_stamp),"
                " last_stamp = ?, last_wall = ? WHERE id = ?",
                (event.stamp, event.stamp, wall, meal_id),
            )
        else:
            raise MalformedEvent(f"unknown meal action {action!r}")

    def _command(
        self, event: Event, data: Mapping[str, Any], event_id: int, meal_id: str | None, wall: float
    ) -> None:
        command_id = data.get("id")
        if command_id is not None and (isinstance(command_id, bool) or not isinstance(command_id, int | str)):
            raise MalformedEvent(f"id must be an integer or a string, not {type(command_id).__name__}")
        args = data.get("args")
        if args is not None and not isinstance(args, Mapping):
            raise MalformedEvent(f"args must be an object, not {type(args).__name__}")
        accepted = _opt_bool(data, "accepted")
        self._conn.execute(
            "INSERT INTO commands (event_id, meal_id, command_id, command, source, args, accepted,"
            " state_before, state_after, reason, code, stamp, wall_time)"
            " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                event_id,
                meal_id,
                command_id,
                _opt_str(data, "command"),
                _opt_str(data, "source"),
                encode_json(dict(args or {})),
                None if accepted is None else int(accepted),
                _opt_str(data, "state_before"),
                _opt_str(data, "state_after"),
                _opt_str(data, "reason"),
                _opt_str(data, "code"),
                event.stamp,
                wall,
            ),
        )

    def _recognition(
        self, event: Event, data: Mapping[str, Any], event_id: int, meal_id: str | None, wall: float
    ) -> None:
        self._conn.execute(
            "INSERT INTO recognitions (event_id, meal_id, event, origin, heard, transcript, confidence,"
            " decision, code, reason, command, stamp, wall_time)"
            " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                event_id,
                meal_id,
                _opt_str(data, "event"),
                _opt_str(data, "origin"),
                _opt_str(data, "heard"),
                _opt_str(data, "transcript"),
                _opt_float(data, "confidence"),
                _opt_str(data, "decision"),
                _opt_str(data, "code"),
                _opt_str(data, "reason"),
                _opt_str(data, "command"),
                event.stamp,
                wall,
            ),
        )

    def _fault(
        self, event: Event, data: Mapping[str, Any], event_id: int, meal_id: str | None, wall: float
    ) -> None:
        self._conn.execute(
            "INSERT INTO faults (event_id, meal_id, code, message, state, stamp, wall_time)"
            " VALUES (?, ?, ?, ?, ?, ?, ?)",
            (
                event_id,
                meal_id,
                _opt_str(data, "code") or "fault",
                _opt_str(data, "message"),
                _opt_str(data, "state"),
                event.stamp,
                wall,
            ),
        )
