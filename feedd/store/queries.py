"""Read queries of the meal log. Each takes a connection the caller owns (one per call, any thread).

Lists are newest first; a meal's bites and scoops are in the order they happened.
"""

from __future__ import annotations

import json
import sqlite3
from typing import Any

from feedd.errors import BadInput, NotFound
from feedd.store import results
from feedd.store.records import (
    BiteRecord,
    CommandRecord,
    EventRecord,
    FaultRecord,
    Meal,
    MealSummary,
    Point,
    ResultRecord,
    ResumableMeal,
    ScoopRecord,
)

MAX_PAGE = 1000

# A BITE row summarises its bite; scoops count only for a bite with no BITE row (interrupted).
_UNFINISHED_SCOOP = (
    "s.meal_id = m.id AND NOT EXISTS "
    "(SELECT 1 FROM bites b2 WHERE b2.meal_id = s.meal_id AND b2.bite_index IS s.bite_index)"
)
_MEAL_SUMMARY = f"""
SELECT m.id, m.status, m.food, m.autonomy, m.end_reason, m.started_wall, m.ended_wall,
    coalesce(m.ended_stamp, m.last_stamp) - m.started_stamp AS duration_s,
    (SELECT count(*) FROM bites b WHERE b.meal_id = m.id AND b.result = 'taken') AS bites_taken,
    (SELECT count(*) FROM bites b WHERE b.meal_id = m.id) AS bite_attempts,
    (SELECT total(b.rescoops) FROM bites b WHERE b.meal_id = m.id)
        + (SELECT count(*) FROM scoops s WHERE {_UNFINISHED_SCOOP} AND s.attempt > 1) AS rescoops,
    (SELECT total(b.estimated_grams) FROM bites b WHERE b.meal_id = m.id AND b.result = 'taken')
        AS grams_estimated,
    (SELECT sum(b.true_grams) FROM bites b WHERE b.meal_id = m.id AND b.result = 'taken') AS grams_true,
    (SELECT total(b.path_length_m) FROM bites b WHERE b.meal_id = m.id)
        + (SELECT total(s.path_length_m) FROM scoops s WHERE {_UNFINISHED_SCOOP}) AS path_length_m
FROM meals m
"""


def check_page(limit: int, offset: int) -> None:
    if not 1 <= limit <= MAX_PAGE:
        raise BadInput(f"limit must be between 1 and {MAX_PAGE}, not {limit}")
    if offset < 0:
        raise BadInput(f"offset must not be negative, not {offset}")


def _point(value: Any) -> Point | None:
    """A point stored as a JSON array by the generic result path (None unless it is three numbers)."""
    if not isinstance(value, list) or len(value) != 3:
        return None
    try:
        return (float(value[0]), float(value[1]), float(value[2]))
    except (TypeError, ValueError):
        return None


def _opt_bool(value: Any) -> bool | None:
    return None if value is None else bool(value)


def _opt_str(value: Any) -> str | None:
    """A text column that may be missing or empty (a flow with one bowl may send "")."""
    return str(value) if value not in (None, "") else None


def _summary(row: sqlite3.Row) -> MealSummary:
    return MealSummary(
        id=row["id"],
        status=row["status"],
        food=row["food"],
        autonomy=row["autonomy"],
        started_at=row["started_wall"],
        ended_at=row["ended_wall"],
        duration_s=row["duration_s"],
        bites_taken=int(row["bites_taken"]),
        bite_attempts=int(row["bite_attempts"]),
        rescoops=int(row["rescoops"]),
        grams_estimated=float(row["grams_estimated"]),
        grams_true=row["grams_true"],
        path_length_m=float(row["path_length_m"]),
        end_reason=row["end_reason"],
    )


def list_meals(conn: sqlite3.Connection, limit: int, offset: int) -> list[MealSummary]:
    check_page(limit, offset)
    rows = conn.execute(
        _MEAL_SUMMARY + " ORDER BY m.started_wall DESC, m.rowid DESC LIMIT ? OFFSET ?", (limit, offset)
    )
    return [_summary(row) for row in rows]


def get_meal(conn: sqlite3.Connection, meal_id: str) -> Meal:
    row = conn.execute(_MEAL_SUMMARY + " WHERE m.id = ?", (meal_id,)).fetchone()
    if row is None:
        raise NotFound(f"no meal {meal_id!r} in the meal log")
    in_meal = (" WHERE meal_id = ?", (meal_id,))
    bite_rows = results.read_rows(conn, "bites", *in_meal, " ORDER BY id")
    scoop_rows = results.read_rows(conn, "scoops", *in_meal, " ORDER BY id")
    bites = tuple(
        BiteRecord(
            meal_id=b["meal_id"],
            bite_index=b["bite_index"],
            result=b["result"],
            estimated_grams=b["estimated_grams"],
            true_grams=b["true_grams"],
            rescoops=b["rescoops"],
            mouth_error_m=b["mouth_error_m"],
            mouth_estimate=_point(b["mouth_estimate"]),
            path_length_m=b["path_length_m"],
            duration_s=b["duration_s"],
            stamp=b["stamp"],
            wall_time=b["wall_time"],
            # Columns the generic result path added when a bite first carried them (absent before).
            food=_opt_str(b.get("food")),
            bowl=_opt_str(b.get("bowl")),
        )
        for b in bite_rows
    )
    scoops = tuple(
        ScoopRecord(
            meal_id=s["meal_id"],
            bite_index=s["bite_index"],
            attempt=s["attempt"],
            scoop_point=_point(s["scoop_point"]),
            correlation=s["correlation"],
            estimated_grams=s["estimated_grams"],
            enough=s["enough"],
            true_grams=s["true_grams"],
            path_length_m=s["path_length_m"],
            stamp=s["stamp"],
            wall_time=s["wall_time"],
            food=_opt_str(s.get("food")),
            bowl=_opt_str(s.get("bowl")),
        )
        for s in scoop_rows
    )
    others = {
        table: tuple(_result(kind, r) for r in results.read_rows(conn, table, *in_meal, " ORDER BY id"))
        for kind, table in sorted(results.result_tables(conn).items())
        if table not in ("bites", "scoops")
    }
    return Meal(summary=_summary(row), bites=bites, scoops=scoops, results=others)


def _result(kind: str, row: dict[str, Any]) -> ResultRecord:
    own = {name: row.pop(name, None) for name in results.OWN_COLUMNS}
    return ResultRecord(
        kind=kind,
        meal_id=own["meal_id"],
        run_id=own["run_id"],
        source=own["source"],
        command_id=own["command_id"],
        stamp=own["stamp"],
        wall_time=float(own["wall_time"] or 0.0),
        data={k: v for k, v in row.items() if v is not None},
    )


def list_results(
    conn: sqlite3.Connection, kind: str, meal_id: str | None, limit: int, offset: int
) -> list[ResultRecord]:
    """Results of one kind (sips, hand-overs, ...), newest first; none yet is an empty list."""
    check_page(limit, offset)
    table = results.table_of(conn, kind)
    if table is None:
        return []
    where, params = _where_meal(meal_id)
    page = " ORDER BY id DESC LIMIT ? OFFSET ?"
    rows = results.read_rows(conn, table, where, (*params, limit, offset), page)
    return [_result(kind, r) for r in rows]


def _where_meal(meal_id: str | None) -> tuple[str, tuple[Any, ...]]:
    return ("", ()) if meal_id is None else (" WHERE meal_id = ?", (meal_id,))


def list_commands(
    conn: sqlite3.Connection, meal_id: str | None, limit: int, offset: int
) -> list[CommandRecord]:
    check_page(limit, offset)
    where, params = _where_meal(meal_id)
    rows = conn.execute(
        f"SELECT * FROM commands{where} ORDER BY id DESC LIMIT ? OFFSET ?", (*params, limit, offset)
    )
    return [
        CommandRecord(
            meal_id=r["meal_id"],
            command_id=r["command_id"],
            command=r["command"],
            source=r["source"],
            args=json.loads(r["args"]) if r["args"] else {},
            accepted=_opt_bool(r["accepted"]),
            state_before=r["state_before"],
            state_after=r["state_after"],
            reason=r["reason"],
            code=r["code"],
            stamp=r["stamp"],
            wall_time=r["wall_time"],
        )
        for r in rows
    ]


def list_faults(conn: sqlite3.Connection, meal_id: str | None, limit: int, offset: int) -> list[FaultRecord]:
    check_page(limit, offset)
    where, params = _where_meal(meal_id)
    rows = conn.execute(
        f"SELECT * FROM faults{where} ORDER BY id DESC LIMIT ? OFFSET ?", (*params, limit, offset)
    )
    return [
        FaultRecord(
            meal_id=r["meal_id"],
            code=r["code"],
            message=r["message"],
            state=r["state"],
            stamp=r["stamp"],
            wall_time=r["wall_time"],
        )
        for r in rows
    ]


def list_events(
    conn: sqlite3.Connection, meal_id: str | None, kind: str | None, limit: int, offset: int
) -> list[EventRecord]:
    check_page(limit, offset)
    clauses, params = [], []
    if meal_id is not None:
        clauses.append("meal_id = ?")
        params.append(meal_id)
    if kind is not None:
        clauses.append("kind = ?")
        params.append(kind)
    where = f" WHERE {' AND '.join(clauses)}" if clauses else ""
    rows = conn.execute(
        f"SELECT * FROM events{where} ORDER BY id DESC LIMIT ? OFFSET ?", (*params, limit, offset)
    )
    return [
        EventRecord(
            id=r["id"],
            kind=r["kind"],
            seq=r["seq"],
            stamp=r["stamp"],
            wall_time=r["wall_time"],
            meal_id=r["meal_id"],
            data=json.loads(r["data"]),
            error=r["error"],
        )
        for r in rows
    ]


def resumable_meal(conn: sqlite3.Connection, meal_id: str) -> ResumableMeal | None:
    """``meal_id`` if it is interrupted (so it may be resumed), with its bite count and last bite index."""
    row = conn.execute(
        "SELECT id, food, autonomy, started_wall FROM meals WHERE id = ? AND status = 'interrupted'",
        (meal_id,),
    ).fetchone()
    if row is None:
        return None
    taken = conn.execute(
        "SELECT count(*) FROM bites WHERE meal_id = ? AND result = 'taken'", (meal_id,)
    ).fetchone()[0]
    last = conn.execute(
        "SELECT max(i) FROM (SELECT max(bite_index) AS i FROM bites WHERE meal_id = ?"
        " UNION ALL SELECT max(bite_index) FROM scoops WHERE meal_id = ?)",
        (meal_id, meal_id),
    ).fetchone()[0]
    return ResumableMeal(
        meal_id=row["id"],
        food=row["food"],
        autonomy=row["autonomy"],
        bites_taken=int(taken),
        last_bite_index=int(last or 0),
        started=float(row["started_wall"]),
    )
