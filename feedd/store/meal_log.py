"""The meal log: one SQLite file that records meals, scoops, bites, commands and faults from the bus.

Crash safety: every stored event is committed by the writer thread as soon as it is dequeued (WAL,
synchronous=FULL), so a SIGKILL loses at most what was still queued; the next open finds the meal that
was in progress and marks it interrupted. One process records in a log at a time (feedd/store/owner.py):
another is refused, so it cannot take a live meal for a crashed one. Reads and profile writes open their
own short-lived connection, so they are safe from any thread (the API calls them through
``asyncio.to_thread``).
"""

from __future__ import annotations

import contextlib
import logging
import sqlite3
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

from feedd.errors import FeeddError
from feedd.events import TELEMETRY, Event, EventBus, EventKind
from feedd.store import owner, profiles, queries, results
from feedd.store.ingest import QueuedEvent, mark_interrupted
from feedd.store.records import (
    CommandRecord,
    EventRecord,
    FaultRecord,
    Meal,
    MealSummary,
    Profile,
    ResultRecord,
    ResumableMeal,
)
from feedd.store.schema import Synchronous, connect, migrate
from feedd.store.writer import EventWriter

log = logging.getLogger(__name__)

MEAL_LOG_FILE = "meals.sqlite3"
# Telemetry (motion progress, perception, heartbeats) arrives at tens of Hz and is not history.
# Everything else is stored, a kind this build does not name too (a new flow's results).
STORED_KINDS = frozenset(EventKind) - TELEMETRY
INTERRUPTED_REASON = "the daemon stopped before the meal ended"


class MealLog:
    def __init__(
        self,
        path: Path,
        *,
        kinds: Iterable[EventKind] | None = None,
        synchronous: Synchronous = "FULL",
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._kinds = None if kinds is None else frozenset(kinds)  # None: all but telemetry
        self._wall = wall_clock
        self._owner = owner.acquire(self.path)  # before recovery: another live process's meals are not ours
        try:
            conn = connect(self.path, synchronous=synchronous)
            try:
                migrate(conn)
                self.recovered_meals: tuple[str, ...] = self._recover(conn)
            finally:
                conn.close()
            self._writer = EventWriter(self.path, synchronous=synchronous)
            self._writer.start()
        except BaseException:
            owner.release(self._owner)
            raise
        self._detachers: list[Callable[[], None]] = []
        self._closed = False

    @classmethod
    def in_data_dir(cls, data_dir: Path, **kwargs: Any) -> MealLog:
        return cls(Path(data_dir) / MEAL_LOG_FILE, **kwargs)

    def _recover(self, conn: sqlite3.Connection) -> tuple[str, ...]:
        """Meals still open at start-up were cut short by a crash: mark them, with a fault row each."""
        conn.execute("BEGIN IMMEDIATE")
        try:
            rows = conn.execute(
                "SELECT id, last_stamp FROM meals WHERE status = 'open' ORDER BY rowid"
            ).fetchall()
            for row in rows:
                mark_interrupted(
                    conn, row["id"], why=INTERRUPTED_REASON, stamp=row["last_stamp"], wall_time=self._wall()
                )
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        for row in rows:
            log.warning("meal %s was interrupted (found open in %s)", row["id"], self.path)
        return tuple(row["id"] for row in rows)

    # -- writing ------------------------------------------------------------------------------------

    def attach(self, bus: EventBus) -> Callable[[], None]:
        """Record ``bus``'s events from now on; returns a function that stops recording."""
        detach = bus.listen(self._on_event)
        self._detachers.append(detach)
        return detach

    def _on_event(self, event: Event) -> None:
        # Runs inside EventBus.publish on the event loop: enqueue only, never touch the disk here.
        if event.kind in TELEMETRY if self._kinds is None else event.kind not in self._kinds:
            return
        if self._closed:
            log.warning("meal log is closed; %s event seq %s not stored", event.kind, event.seq)
            return
        self._writer.put(QueuedEvent(event=event, wall_time=self._wall()))

    def flush(self, timeout: float | None = 10.0) -> None:
        """Block until every event enqueued before this call is committed. A no-op once closed."""
        if self._closed:
            return
        if not self._writer.alive:
            raise FeeddError("the meal log writer is not running", code="store_failed")
        if not self._writer.flush(timeout):
            raise TimeoutError(f"meal log not flushed within {timeout} s")

    def close(self, timeout: float | None = 10.0) -> None:
        """Stop recording, commit what is queued and join the writer."""
        if self._closed:
            return
        for detach in self._detachers:
            with contextlib.suppress(ValueError):  # already detached by the caller
                detach()
        self._detachers.clear()
        self._closed = True
        try:
            self._writer.stop(timeout)
        finally:
            if not self._writer.alive:  # a writer still committing keeps the log this process's
                owner.release(self._owner)

    def __enter__(self) -> MealLog:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    @property
    def stats(self) -> dict[str, int]:
        """Events committed, dropped after retries, and kept as raw JSON only (malformed)."""
        w = self._writer
        return {"committed": w.committed, "dropped": w.dropped, "malformed": w.malformed}

    # -- reading (any thread) -------------------------------------------------------------------------

    @contextlib.contextmanager
    def _connection(self, *, write: bool = False) -> Iterator[sqlite3.Connection]:
        conn = connect(self.path, writer=write)
        try:
            yield conn
        finally:
            conn.close()

    def list_meals(self, limit: int = 50, offset: int = 0) -> list[MealSummary]:
        with self._connection() as conn:
            return queries.list_meals(conn, limit, offset)

    def get_meal(self, meal_id: str) -> Meal:
        """The meal with its bites and scoops; raises NotFound."""
        with self._connection() as conn:
            return queries.get_meal(conn, meal_id)

    def resumable_meal(self) -> ResumableMeal | None:
        """The meal this start found open (the last, if several), while it is still interrupted: the
        daemon offers it for resuming (a MEAL event with action "resumed" reopens it, same id)."""
        if not self.recovered_meals:
            return None
        with self._connection() as conn:
            return queries.resumable_meal(conn, self.recovered_meals[-1])

    def list_commands(
        self, meal_id: str | None = None, limit: int = 50, offset: int = 0
    ) -> list[CommandRecord]:
        with self._connection() as conn:
            return queries.list_commands(conn, meal_id, limit, offset)

    def list_faults(self, meal_id: str | None = None, limit: int = 50, offset: int = 0) -> list[FaultRecord]:
        with self._connection() as conn:
            return queries.list_faults(conn, meal_id, limit, offset)

    def list_results(
        self, kind: EventKind | str, meal_id: str | None = None, limit: int = 50, offset: int = 0
    ) -> list[ResultRecord]:
        """A flow's results of one kind (``sip``, ``handover``, ``tool``, ...), newest first."""
        with self._connection() as conn:
            return queries.list_results(conn, str(kind), meal_id, limit, offset)

    def result_kinds(self) -> list[str]:
        """The result kinds stored so far (each has its table)."""
        with self._connection() as conn:
            return sorted(results.result_tables(conn))

    def list_events(
        self,
        meal_id: str | None = None,
        kind: EventKind | str | None = None,
        limit: int = 100,
        offset: int = 0,
    ) -> list[EventRecord]:
        """Stored events as published (unknown fields included), newest first."""
        with self._connection() as conn:
            return queries.list_events(conn, meal_id, None if kind is None else str(kind), limit, offset)

    # -- profiles (any thread) ------------------------------------------------------------------------

    def save_profile(self, name: str, settings: Mapping[str, Any]) -> Profile:
        """Create or replace the profile ``name``; raises BadInput for a bad name or non-JSON settings."""
        with self._connection(write=True) as conn:
            return profiles.save(conn, name, settings, self._wall())

    def list_profiles(self) -> list[Profile]:
        with self._connection() as conn:
            return profiles.list_all(conn)

    def load_profile(self, name: str) -> Profile:
        with self._connection() as conn:
            return profiles.load(conn, name)

    def delete_profile(self, name: str) -> None:
        """Delete ``name`` (and clear it as the active profile); raises NotFound."""
        with self._connection(write=True) as conn:
            profiles.delete(conn, name)

    def active_profile(self) -> Profile | None:
        with self._connection() as conn:
            return profiles.active(conn)

    def set_active_profile(self, name: str | None) -> Profile | None:
        with self._connection(write=True) as conn:
            return profiles.set_active(conn, name)
