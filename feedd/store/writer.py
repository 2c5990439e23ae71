"""The meal log's writer thread: the only connection that writes events.

The bus listener only puts events on an unbounded queue, so publishing never waits on the disk. The
writer takes whatever is queued (up to ``MAX_BATCH``) and commits it as one transaction straight away:
at a meal's event rate every event gets its own commit within a millisecond or so, and under a burst
the batches grow instead of the queue.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import sqlite3
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from feedd.store.ingest import EventIngest, QueuedEvent
from feedd.store.schema import Synchronous, connect

log = logging.getLogger(__name__)

MAX_BATCH = 500
_RETRIES = 3  # a locked or briefly failing database gets this many tries before the batch is dropped


@dataclass(frozen=True)
class _FlushMarker:
    done: threading.Event = field(default_factory=threading.Event)


class _Stop:
    pass


_Item = QueuedEvent | _FlushMarker | _Stop


class EventWriter:
    def __init__(self, path: Path, *, synchronous: Synchronous) -> None:
        self._path = path
        self._synchronous: Synchronous = synchronous
        self._queue: queue.SimpleQueue[_Item] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="feedd-meal-log", daemon=True)
        self._ready = threading.Event()
        self._open_error: BaseException | None = None
        self.committed = 0
        self.dropped = 0
        self.malformed = 0

    def start(self) -> None:
        self._thread.start()
        self._ready.wait()
        if self._open_error is not None:
            raise self._open_error

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def put(self, queued: QueuedEvent) -> None:
        self._queue.put(queued)

    def flush(self, timeout: float | None) -> bool:
        """True once everything put before this call is committed (or dropped after retries)."""
        if not self.alive:
            return False
        marker = _FlushMarker()
        self._queue.put(marker)
        return marker.done.wait(timeout)

    def stop(self, timeout: float | None) -> None:
        if self.alive:
            self._queue.put(_Stop())
            self._thread.join(timeout)

    def _run(self) -> None:
        try:
            conn = connect(self._path, synchronous=self._synchronous)
        except BaseException as err:
            self._open_error = err
            self._ready.set()
            return
        self._ready.set()
        ingest = EventIngest(conn)
        try:
            stopping = False
            while not stopping:
                batch = [self._queue.get()]
                while len(batch) < MAX_BATCH:
                    try:
                        batch.append(self._queue.get_nowait())
                    except queue.Empty:
                        break
                try:
                    events = [item for item in batch if isinstance(item, QueuedEvent)]
                    if events:
                        self._commit(conn, ingest, events)
                except Exception:  # the writer must outlive any one batch
                    log.exception("meal log writer failed on a batch of %d items", len(batch))
                finally:
                    for item in batch:
                        if isinstance(item, _FlushMarker):
                            item.done.set()
                        elif isinstance(item, _Stop):
                            stopping = True
        finally:
            conn.close()

    def _commit(self, conn: sqlite3.Connection, ingest: EventIngest, events: list[QueuedEvent]) -> None:
        if self._transaction(conn, ingest, events):
            self.committed += len(events)
            return
        # One event may be what fails the batch: commit them one by one so only that one is lost.
        for queued in events:
            for attempt in range(1, _RETRIES + 1):
                if self._transaction(conn, ingest, [queued]):
                    self.committed += 1
                    break
                time.sleep(0.05 * attempt)
            else:
                self.dropped += 1
                log.error(
                    "meal log dropped %s event seq %s after %d tries",
                    queued.event.kind,
                    queued.event.seq,
                    _RETRIES,
                )

    def _transaction(self, conn: sqlite3.Connection, ingest: EventIngest, events: list[QueuedEvent]) -> bool:
        malformed_before = ingest.malformed
        try:
            conn.execute("BEGIN IMMEDIATE")
            for queued in events:
                ingest.write(queued)
            conn.execute("COMMIT")
        except Exception:
            log.exception("meal log could not commit %d events", len(events))
            if conn.in_transaction:
                with contextlib.suppress(sqlite3.Error):
                    conn.execute("ROLLBACK")
            ingest.malformed = malformed_before
            return False
        self.malformed = ingest.malformed
        return True
