"""The meal log's SQLite schema, its version table and its migrations.

Each entry of ``MIGRATIONS`` takes the file from version ``i`` to ``i + 1``; a new release appends one
and never edits an old one, so a file written by any earlier feedd opens and upgrades in place.
"""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path
from typing import Literal

from feedd.errors import FeeddError

Synchronous = Literal["OFF", "NORMAL", "FULL", "EXTRA"]

_V1 = (
    # Every stored event as published (unknown fields included), and why its typed row failed, if it did.
    """CREATE TABLE events (
        id INTEGER PRIMARY KEY,
        kind TEXT NOT NULL,
        seq INTEGER,
        stamp REAL,
        wall_time REAL NOT NULL,
        meal_id TEXT,
        data TEXT NOT NULL,
        error TEXT
    )""",
    "CREATE INDEX events_meal ON events (meal_id, id)",
    "CREATE INDEX events_kind ON events (kind, id)",
    """CREATE TABLE meals (
        id TEXT PRIMARY KEY,
        status TEXT NOT NULL CHECK (status IN ('open', 'ended', 'interrupted')),
        food TEXT,
        autonomy TEXT,
        start_reason TEXT,
        end_reason TEXT,
        started_stamp REAL,
        started_wall REAL NOT NULL,
        ended_stamp REAL,
        ended_wall REAL,
        last_stamp REAL,
        last_wall REAL,
        event_id INTEGER
    )""",
    "CREATE INDEX meals_started ON meals (started_wall)",
    "CREATE INDEX meals_status ON meals (status)",
    """CREATE TABLE scoops (
        id INTEGER PRIMARY KEY,
        event_id INTEGER NOT NULL,
        meal_id TEXT NOT NULL,
        bite_index INTEGER,
        attempt INTEGER,
        scoop_x REAL,
        scoop_y REAL,
        scoop_z REAL,
        correlation REAL,
        estimated_grams REAL,
        enough INTEGER,
        true_grams REAL,
        path_length_m REAL,
        stamp REAL,
        wall_time REAL NOT NULL
    )""",
    "CREATE INDEX scoops_meal ON scoops (meal_id, bite_index)",
    """CREATE TABLE bites (
        id INTEGER PRIMARY KEY,
        event_id INTEGER NOT NULL,
        meal_id TEXT NOT NULL,
        bite_index INTEGER,
        result TEXT,
        estimated_grams REAL,
        true_grams REAL,
        rescoops INTEGER,
        mouth_error_m REAL,
        mouth_x REAL,
        mouth_y REAL,
        mouth_z REAL,
        path_length_m REAL,
        duration_s REAL,
        stamp REAL,
        wall_time REAL NOT NULL
    )""",
    "CREATE INDEX bites_meal ON bites (meal_id, bite_index)",
    # command_id has no declared type: a Command id is an int, but an input may hand over a string.
    """CREATE TABLE commands (
        id INTEGER PRIMARY KEY,
        event_id INTEGER NOT NULL,
        meal_id TEXT,
        command_id,
        command TEXT,
        source TEXT,
        args TEXT,
        accepted INTEGER,
        state_before TEXT,
        state_after TEXT,
        reason TEXT,
        code TEXT,
        stamp REAL,
        wall_time REAL NOT NULL
    )""",
    "CREATE INDEX commands_meal ON commands (meal_id, id)",
    # event_id is NULL for faults the store itself records (a meal found open on start-up).
    """CREATE TABLE faults (
        id INTEGER PRIMARY KEY,
        event_id INTEGER,
        meal_id TEXT,
        code TEXT NOT NULL,
        message TEXT,
        state TEXT,
        stamp REAL,
        wall_time REAL NOT NULL
    )""",
    "CREATE INDEX faults_meal ON faults (meal_id, id)",
    """CREATE TABLE profiles (
        name TEXT PRIMARY KEY,
        settings TEXT NOT NULL,
        created_wall REAL NOT NULL,
        updated_wall REAL NOT NULL
    )""",
    "CREATE TABLE store_meta (key TEXT PRIMARY KEY, value TEXT)",
)

# v2: what speech recognition heard and decided, beside the commands it led to (SPEECH events).
_V2 = (
    """CREATE TABLE recognitions (
        id INTEGER PRIMARY KEY,
        event_id INTEGER NOT NULL,
        meal_id TEXT,
        event TEXT,
        origin TEXT,
        heard TEXT,
        transcript TEXT,
        confidence REAL,
        decision TEXT,
        code TEXT,
        reason TEXT,
        command TEXT,
        stamp REAL,
        wall_time REAL NOT NULL
    )""",
    "CREATE INDEX recognitions_meal ON recognitions (meal_id, id)",
)

# v3: results (scoops, bites and every other FlowResult kind: sips, hand-overs, tool changes, ...) go
# through one generic path. A kind's table is registered in result_tables; its columns are the event's
# fields, declared INTEGER / REAL / TEXT / BOOLEAN / JSON by the first value seen (ingest.py adds them),
# beside the columns every result has. Points become JSON arrays (scoop_point, mouth_estimate).
_RESULT_COLUMNS = (
    "id INTEGER PRIMARY KEY, event_id INTEGER NOT NULL, meal_id TEXT{meal}, run_id TEXT, source TEXT,"
    " command_id, stamp REAL, wall_time REAL NOT NULL"
)
_V3 = (
    "CREATE TABLE result_tables (kind TEXT PRIMARY KEY, table_name TEXT NOT NULL UNIQUE)",
    "INSERT INTO result_tables (kind, table_name) VALUES ('scoop', 'scoops'), ('bite', 'bites')",
    # A scoop and a bite belong to a meal (meal_id NOT NULL): one outside a meal stays raw JSON only.
    f"""CREATE TABLE scoops_v3 ({_RESULT_COLUMNS.format(meal=" NOT NULL")}, bite_index INTEGER,
        attempt INTEGER, scoop_point JSON, correlation REAL, estimated_grams REAL, enough BOOLEAN,
        true_grams REAL, path_length_m REAL)""",
    """INSERT INTO scoops_v3 (id, event_id, meal_id, run_id, stamp, wall_time, bite_index, attempt,
        scoop_point, correlation, estimated_grams, enough, true_grams, path_length_m)
       SELECT id, event_id, meal_id, meal_id, stamp, wall_time, bite_index, attempt,
        CASE WHEN scoop_x IS NULL THEN NULL ELSE json_array(scoop_x, scoop_y, scoop_z) END,
        correlation, estimated_grams, enough, true_grams, path_length_m FROM scoops""",
    "DROP TABLE scoops",
    "ALTER TABLE scoops_v3 RENAME TO scoops",
    "CREATE INDEX scoops_meal ON scoops (meal_id, bite_index)",
    f"""CREATE TABLE bites_v3 ({_RESULT_COLUMNS.format(meal=" NOT NULL")}, bite_index INTEGER,
        result TEXT, estimated_grams REAL, true_grams REAL, rescoops INTEGER, mouth_error_m REAL,
        mouth_estimate JSON, path_length_m REAL, duration_s REAL)""",
    """INSERT INTO bites_v3 (id, event_id, meal_id, run_id, stamp, wall_time, bite_index, result,
        estimated_grams, true_grams, rescoops, mouth_error_m, mouth_estimate, path_length_m, duration_s)
       SELECT id, event_id, meal_id, meal_id, stamp, wall_time, bite_index, result, estimated_grams,
        true_grams, rescoops, mouth_error_m,
        CASE WHEN mouth_x IS NULL THEN NULL ELSE json_array(mouth_x, mouth_y, mouth_z) END,
        path_length_m, duration_s FROM bites""",
    "DROP TABLE bites",
    "ALTER TABLE bites_v3 RENAME TO bites",
    "CREATE INDEX bites_meal ON bites (meal_id, bite_index)",
)

# The columns every result table has (a new kind's table starts with these, meal_id nullable).
RESULT_TABLE_COLUMNS = _RESULT_COLUMNS.format(meal="")

MIGRATIONS: tuple[tuple[str, ...], ...] = (_V1, _V2, _V3)
SCHEMA_VERSION = len(MIGRATIONS)


def connect(path: Path, *, synchronous: Synchronous = "FULL", writer: bool = True) -> sqlite3.Connection:
    """A connection in autocommit mode: callers open their own ``BEGIN IMMEDIATE`` transactions, so a
    write never upgrades from a read lock half way (the source of SQLITE_BUSY under WAL)."""
    conn = sqlite3.connect(path, timeout=10.0, isolation_level=None)
    conn.row_factory = sqlite3.Row
    if not writer:
        conn.execute("PRAGMA query_only=ON")
        return conn
    conn.execute("PRAGMA journal_mode=WAL")  # persistent in the file; readers need not set it
    # FULL: a committed event also survives a power cut, not only a killed process; the log is
    # low-rate (telemetry is not stored), so the fsync per commit is cheap.
    conn.execute(f"PRAGMA synchronous={synchronous}")
    return conn


def schema_version(conn: sqlite3.Connection) -> int:
    exists = conn.execute(
        "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'schema_version'"
    ).fetchone()
    if exists is None:
        return 0
    row = conn.execute("SELECT max(version) FROM schema_version").fetchone()
    return int(row[0] or 0)


def migrate(conn: sqlite3.Connection) -> int:
    """Bring the file up to ``SCHEMA_VERSION`` in one transaction; returns the version it was at."""
    conn.execute("BEGIN IMMEDIATE")
    try:
        conn.execute(
            "CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL, applied_wall REAL NOT NULL)"
        )
        found = schema_version(conn)
        if found > SCHEMA_VERSION:
            raise FeeddError(
                f"the meal log was written by a newer feedd"
                f" (schema {found}, this one knows {SCHEMA_VERSION})",
                code="store_too_new",
            )
        for version in range(found, SCHEMA_VERSION):
            for statement in MIGRATIONS[version]:
                conn.execute(statement)
            conn.execute(
                "INSERT INTO schema_version (version, applied_wall) VALUES (?, ?)",
                (version + 1, time.time()),
            )
        conn.execute("COMMIT")
    except BaseException:
        conn.execute("ROLLBACK")
        raise
    return found
