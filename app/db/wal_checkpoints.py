"""Checkpoints of a SQLite database's write-ahead log, on a thread of the service's own.

With WAL journaling a commit appends its pages to the log, and a checkpoint copies them back
into the database file and syncs it. By default SQLite runs one inside the commit that takes
the log past 1,000 pages, on the committing thread: in the service that is the event loop,
which stopped for 17 to 20 ms each time in process (20 to 45 ms in an earlier measurement):
the p99 of the quotes' group commits, and about 6% of the time under load. The service's
engine raises that limit to 10,000 pages on its connections, where it is only a safety net
(`make_engine(..., background_checkpoints=True)`), and runs PASSIVE checkpoints here instead,
four times a second. A PASSIVE checkpoint never waits for a reader or a writer (it copies
what no reader still needs), and the sqlite3 module lets go of the GIL while it copies and
syncs.

Each process of the service runs one; two at once are harmless: SQLite answers the second
"busy" (a row of 1, -1, -1), and it tries again at its next turn.
"""

from __future__ import annotations

import logging
import sqlite3
import threading

from sqlalchemy import Engine

from app.db.engine import sqlite_file

log = logging.getLogger(__name__)

#: Seconds between checkpoints: about as often as SQLite's own ran under the quote benchmark
#: (every 1,000 pages, about 7 times in 1.5 s). The log holds what is written meanwhile.
INTERVAL_S = 0.25

#: Failed checkpoints in a row after which each further one is logged as a warning.
WARN_AFTER_FAILURES = 20


class WalCheckpointer:
    """A thread that checkpoints one SQLite database's log every `interval_s` seconds."""

    def __init__(self, path: str, *, interval_s: float = INTERVAL_S) -> None:
        self.path = path
        self.interval_s = interval_s
        #: The last checkpoint's (busy, log frames, frames checkpointed), as SQLite reports it.
        self.last: tuple[int, int, int] | None = None
        #: Checkpoints that ran (SQLite did not answer busy).
        self.checkpoints = 0
        self._failures = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="wal-checkpoints", daemon=True)

    @classmethod
    def for_engine(cls, engine: Engine) -> WalCheckpointer | None:
        """The checkpointer of the engine's database, or None if it has no log to checkpoint
        (PostgreSQL, or SQLite in memory)."""
        path = sqlite_file(engine.url)
        return None if path is None else cls(path)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread, after one last checkpoint."""
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        connection: sqlite3.Connection | None = None
        while True:
            stopping = self._stop.wait(self.interval_s)
            try:
                if connection is None:
                    connection = sqlite3.connect(
                        self.path, isolation_level=None, check_same_thread=False
                    )
                self._checkpoint(connection)
            except Exception:
                # Anything at all (the file briefly unreadable, say): the next turn tries
                # again, the log only grows meanwhile, and SQLite's own checkpoint at 10,000
                # pages still bounds it.
                self._failures += 1
                level = logging.WARNING if self._failures >= WARN_AFTER_FAILURES else logging.DEBUG
                log.log(level, "WAL checkpoint of %s failed", self.path, exc_info=True)
            if stopping:
                break
        if connection is not None:
            connection.close()

    def _checkpoint(self, connection: sqlite3.Connection) -> None:
        row = connection.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchone()
        self.last = (int(row[0]), int(row[1]), int(row[2]))
        if self.last[0] == 0:
            self.checkpoints += 1
        self._failures = 0
