"""Named settings profiles (a person, a setting: seated, bed) and which one is active.

The store keeps settings as given; checking them against the config model is the caller's job.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Mapping
from typing import Any

from feedd.errors import BadInput, NotFound
from feedd.store.records import Profile

MAX_NAME = 64
_ACTIVE_KEY = "active_profile"


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not name.strip() or len(name) > MAX_NAME or name != name.strip():
        raise BadInput(f"a profile name is 1 to {MAX_NAME} characters without surrounding spaces: {name!r}")
    return name


def _profile(row: sqlite3.Row) -> Profile:
    return Profile(
        name=row["name"],
        settings=json.loads(row["settings"]),
        created_at=row["created_wall"],
        updated_at=row["updated_wall"],
    )


def save(conn: sqlite3.Connection, name: str, settings: Mapping[str, Any], now: float) -> Profile:
    _check_name(name)
    if not isinstance(settings, Mapping):
        raise BadInput(f"profile settings must be an object, not {type(settings).__name__}")
    try:
        # Strict: what cannot round-trip through JSON would come back different from what was saved.
        encoded = json.dumps(dict(settings), allow_nan=False)
    except (TypeError, ValueError) as err:
        raise BadInput(f"profile {name!r}: settings are not plain JSON ({err})") from None
    conn.execute("BEGIN IMMEDIATE")
    try:
        conn.execute(
            "INSERT INTO profiles (name, settings, created_wall, updated_wall) VALUES (?, ?, ?, ?)"
            " ON CONFLICT (name) DO UPDATE"
            " SET settings = excluded.settings, updated_wall = excluded.updated_wall",
            (name, encoded, now, now),
        )
        row = conn.execute("SELECT * FROM profiles WHERE name = ?", (name,)).fetchone()
        conn.execute("COMMIT")
    except BaseException:
        conn.execute("ROLLBACK")
        raise
    return _profile(row)


def list_all(conn: sqlite3.Connection) -> list[Profile]:
    return [_profile(row) for row in conn.execute("SELECT * FROM profiles ORDER BY name")]


def load(conn: sqlite3.Connection, name: str) -> Profile:
    row = conn.execute("SELECT * FROM profiles WHERE name = ?", (name,)).fetchone()
    if row is None:
        raise NotFound(f"no profile {name!r}")
    return _profile(row)


def delete(conn: sqlite3.Connection, name: str) -> None:
    conn.execute("BEGIN IMMEDIATE")
    try:
        gone = conn.execute("DELETE FROM profiles WHERE name = ?", (name,)).rowcount
        conn.execute("DELETE FROM store_meta WHERE key = ? AND value = ?", (_ACTIVE_KEY, name))
        conn.execute("COMMIT")
    except BaseException:
        conn.execute("ROLLBACK")
        raise
    if not gone:
        raise NotFound(f"no profile {name!r}")


def active(conn: sqlite3.Connection) -> Profile | None:
    row = conn.execute(
        "SELECT p.* FROM store_meta m JOIN profiles p ON p.name = m.value WHERE m.key = ?", (_ACTIVE_KEY,)
    ).fetchone()
    return None if row is None else _profile(row)


def set_active(conn: sqlite3.Connection, name: str | None) -> Profile | None:
    """Make ``name`` the active profile (None: no profile is active)."""
    conn.execute("BEGIN IMMEDIATE")
    try:
        if name is None:
            conn.execute("DELETE FROM store_meta WHERE key = ?", (_ACTIVE_KEY,))
            profile = None
        else:
            row = conn.execute("SELECT * FROM profiles WHERE name = ?", (name,)).fetchone()
            if row is None:
                raise NotFound(f"no profile {name!r}")
            conn.execute(
                "INSERT INTO store_meta (key, value) VALUES (?, ?)"
                " ON CONFLICT (key) DO UPDATE SET value = excluded.value",
                (_ACTIVE_KEY, name),
            )
            profile = _profile(row)
        conn.execute("COMMIT")
    except BaseException:
        conn.execute("ROLLBACK")
        raise
    return profile
