"""The one generic path for typed results (scoops, bites, sips, hand-overs, tool changes, any new kind).

A flow publishes a ``FlowResult`` as one event whose fields are the dataclass's; the store keeps it in the
kind's own table, registered in ``result_tables``: one row per event, one column per field. A column's
type is declared by the first value seen (INTEGER, REAL, TEXT, BOOLEAN, or JSON for lists and objects)
and holds it from then on, so a later value of another type is refused (the event stays raw JSON with
the reason) instead of mixing types in a column. A new flow therefore needs no new ingest case and no
migration: its first result creates its table.

Every result table also has the columns of ``schema.RESULT_TABLE_COLUMNS``: the meal (the event's own
``meal_id`` or the open meal), the flow's ``run_id`` (the meal id when it gives none), and the command
that led to it (``source``, ``command_id``) when the flow says.
"""

from __future__ import annotations

import json
import numbers
import re
import sqlite3
from collections.abc import Mapping
from typing import Any

from feedd.store.schema import RESULT_TABLE_COLUMNS

# Filled from the event (validated) rather than from a data column of the same name.
LINK_COLUMNS = ("meal_id", "run_id", "source", "command_id")
# The store's own bookkeeping: a field of these names stays in the raw event only.
OWN_COLUMNS = frozenset({"id", "event_id", "stamp", "wall_time", *LINK_COLUMNS})
# A field name that can be a column as it is (SQLite names are case-blind: lower case only).
_NAME = re.compile(r"[a-z_][a-z0-9_]{0,62}")
# A kind that publishes ever-new field names must not grow a table without end.
MAX_DATA_COLUMNS = 100

INTEGER, REAL, TEXT, BOOLEAN, JSON = "INTEGER", "REAL", "TEXT", "BOOLEAN", "JSON"


class BadResult(ValueError):
    """A result the kind's table cannot hold as it is (the raw event is stored regardless)."""


def _is_bool(value: Any) -> bool:
    dtype = getattr(value, "dtype", None)  # numpy's bool scalar is not a bool
    numpy_bool = dtype is not None and dtype.kind == "b" and getattr(value, "ndim", 1) == 0
    return isinstance(value, bool) or numpy_bool


def _is_nested(value: Any) -> bool:
    array = callable(getattr(value, "tolist", None)) and getattr(value, "ndim", 0) > 0
    return isinstance(value, Mapping | list | tuple) or array


def column_type(value: Any) -> str | None:
    """The declared type a first value gives its column (None: no column until a value comes)."""
    if value is None:
        return None
    if _is_bool(value):
        return BOOLEAN
    if isinstance(value, numbers.Integral):
        return INTEGER
    if isinstance(value, numbers.Real):
        return REAL
    if isinstance(value, str):
        return TEXT
    return JSON


def _a(declared: str) -> str:
    return {
        INTEGER: "an integer",
        REAL: "a number",
        TEXT: "a string",
        BOOLEAN: "true or false",
        JSON: "a list or an object",
    }.get(declared, declared)


def to_cell(name: str, declared: str, value: Any, encode: Any) -> Any:
    """``value`` as stored in a column declared ``declared``; raises BadResult on a type mismatch."""
    if value is None:
        return None
    kind = type(value).__name__
    if declared == BOOLEAN:
        if _is_bool(value):
            return int(bool(value))
    elif declared == INTEGER:
        if isinstance(value, numbers.Integral) and not _is_bool(value):
            return int(value)
    elif declared == REAL:
        if isinstance(value, numbers.Real) and not _is_bool(value):
            return float(value)
    elif declared == TEXT:
        if isinstance(value, str):
            return value
    elif declared == JSON:
        if _is_nested(value):
            return encode(value)
    else:  # a column declared some other way (by hand): keep the value as JSON when it is nested
        return encode(value) if _is_nested(value) else value
    raise BadResult(f"{name} must be {_a(declared)}, not {kind}")


def from_cell(declared: str, value: Any) -> Any:
    if value is None:
        return None
    if declared == BOOLEAN:
        return bool(value)
    if declared == JSON and isinstance(value, str):
        return json.loads(value)
    return value


def table_of(conn: sqlite3.Connection, kind: str) -> str | None:
    row = conn.execute("SELECT table_name FROM result_tables WHERE kind = ?", (kind,)).fetchone()
    return None if row is None else str(row[0])


def result_tables(conn: sqlite3.Connection) -> dict[str, str]:
    """Every result kind the log holds, with its table."""
    return {str(r[0]): str(r[1]) for r in conn.execute("SELECT kind, table_name FROM result_tables")}


def columns(conn: sqlite3.Connection, table: str) -> dict[str, str]:
    """The table's columns and their declared types (read each time: a rolled-back ALTER leaves no trace)."""
    return {str(r[1]): str(r[2]).upper() for r in conn.execute(f'PRAGMA table_info("{table}")')}


def _create_table(conn: sqlite3.Connection, kind: str) -> str:
    if not _NAME.fullmatch(kind):
        raise BadResult(f"a result kind must be lower-case letters, digits and _, not {kind!r}")
    table = f"{kind}s"
    taken = conn.execute("SELECT 1 FROM sqlite_master WHERE name = ?", (table,)).fetchone()
    if taken is not None:
        raise BadResult(f"result kind {kind!r}: the meal log already has a table {table!r} of its own")
    conn.execute(f'CREATE TABLE "{table}" ({RESULT_TABLE_COLUMNS})')
    conn.execute(f'CREATE INDEX "{table}_meal" ON "{table}" (meal_id, id)')
    conn.execute("INSERT INTO result_tables (kind, table_name) VALUES (?, ?)", (kind, table))
    return table


def _link(data: Mapping[str, Any], meal_id: str | None) -> dict[str, Any]:
    run_id, source, command_id = data.get("run_id"), data.get("source"), data.get("command_id")
    for name, value in (("run_id", run_id), ("source", source)):
        if value is not None and not isinstance(value, str):
            raise BadResult(f"{name} must be a string, not {type(value).__name__}")
    if command_id is not None and (_is_bool(command_id) or not isinstance(command_id, int | str)):
        raise BadResult(f"command_id must be an integer or a string, not {type(command_id).__name__}")
    return {"meal_id": meal_id, "run_id": run_id or meal_id, "source": source, "command_id": command_id}


def write_result(
    conn: sqlite3.Connection,
    kind: str,
    data: Mapping[str, Any],
    *,
    event_id: int,
    meal_id: str | None,
    stamp: float | None,
    wall: float,
    encode: Any,
) -> str:
    """One result row in its kind's table (created, or widened by new columns, as needed); the table.

    Runs inside the caller's savepoint: a refused result leaves neither a row nor a new column."""
    table = table_of(conn, kind) or _create_table(conn, kind)
    known = columns(conn, table)
    row: dict[str, Any] = {"event_id": event_id, "stamp": stamp, "wall_time": wall, **_link(data, meal_id)}
    data_columns = sum(1 for name in known if name not in OWN_COLUMNS)
    for name, value in data.items():
        if name in OWN_COLUMNS or not isinstance(name, str) or not _NAME.fullmatch(name):
            continue  # kept in the raw event only
        declared = known.get(name)
        if declared is None:
            declared = column_type(value)
            if declared is None or data_columns >= MAX_DATA_COLUMNS:
                continue
            conn.execute(f'ALTER TABLE "{table}" ADD COLUMN "{name}" {declared}')
            known[name] = declared
            data_columns += 1
        row[name] = to_cell(name, declared, value, encode)
    names = ", ".join(f'"{n}"' for n in row)
    marks = ", ".join("?" for _ in row)
    conn.execute(f'INSERT INTO "{table}" ({names}) VALUES ({marks})', tuple(row.values()))
    return table


def read_rows(
    conn: sqlite3.Connection, table: str, where: str, params: tuple[Any, ...], tail: str = ""
) -> list[dict[str, Any]]:
    """Rows of a result table as dicts, each column decoded by its declared type."""
    types = columns(conn, table)
    rows = conn.execute(f'SELECT * FROM "{table}"{where}{tail}', params)
    return [{k: from_cell(types.get(k, ""), row[k]) for k in row.keys()} for row in rows]  # noqa: SIM118 - a Row iterates values
