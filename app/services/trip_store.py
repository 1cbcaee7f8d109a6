"""The trips of a batch job that are not held in memory: a scratch SQLite file.

A fleet log may hold any number of trips, and a trip's rows may come anywhere in the file, so
a job cannot finish a trip before the file's end. It keeps a bounded number open in its
`models.TripCounter` and suspends the rest here, as `TripCounter.suspend` records keyed by
(vehicle_id, trip_id), with failed trips as records without a state. The file is scratch: no
journal and no fsync, since a job that is run again (after a crash) starts a new one. Its
memory is SQLite's page cache, whatever the number of trips. A job given back keeps its store,
with the point it reached, as the file its next attempt resumes from (`job_resume`).
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

#: Keys per lookup statement (two parameters each, far below SQLite's limit).
_LOOKUP_KEYS = 400
_PAGE_CACHE_KIB = 8192

Key = tuple[str, str]


class TripStore:
    """Suspended trips of one job, by (vehicle_id, trip_id); None marks a failed trip."""

    def __init__(self, path: Path, *, reopen: bool = False) -> None:
        """A new, empty store at `path`; with `reopen`, the store a job kept there."""
        if not reopen:
            path.unlink(missing_ok=True)
        self.path = path
        self._db = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
        try:
            self._pragmas()
            if not reopen:
                self._create()
        except BaseException:
            self.close()
            raise
        self.empty = not reopen

    def _pragmas(self) -> None:
        self._db.executescript(
            f"""
            PRAGMA journal_mode = OFF;
            PRAGMA synchronous = OFF;
            PRAGMA cache_size = -{_PAGE_CACHE_KIB};
            """
        )

    def _create(self) -> None:
        self._db.executescript(
            """
            CREATE TABLE trip (
                vehicle_id TEXT NOT NULL,
                trip_id TEXT NOT NULL,
                state BLOB,
                PRIMARY KEY (vehicle_id, trip_id)
            ) WITHOUT ROWID;
            CREATE TABLE point (body TEXT NOT NULL);
            """
        )

    def put(self, entries: Sequence[tuple[str, str, bytes | None]]) -> None:
        """Store trips, replacing what was stored under their keys."""
        if not entries:
            return
        self._db.execute("BEGIN")
        self._db.executemany("INSERT OR REPLACE INTO trip VALUES (?, ?, ?)", entries)
        self._db.execute("COMMIT")
        self.empty = False

    def get(self, keys: list[Key]) -> dict[Key, bytes | None]:
        """The entries stored under those keys that have one (None for a failed trip).

        A trip resumed from here stays stored until it is put again, which every open trip
        is, at the latest at the file's end."""
        found: dict[Key, bytes | None] = {}
        if self.empty:
            return found
        for start in range(0, len(keys), _LOOKUP_KEYS):
            some = keys[start : start + _LOOKUP_KEYS]
            query = (
                "SELECT trip.vehicle_id, trip.trip_id, trip.state "
                f"FROM (VALUES {', '.join(['(?, ?)'] * len(some))}) AS wanted "
                "JOIN trip ON trip.vehicle_id = wanted.column1 AND trip.trip_id = wanted.column2"
            )
            parameters = [part for key in some for part in key]
            for vehicle_id, trip_id, state in self._db.execute(query, parameters):
                found[(vehicle_id, trip_id)] = state
        return found

    def suspended(self, after: Key | None = None) -> Iterator[tuple[str, str, bytes]]:
        """Every suspended trip, by vehicle_id then trip_id (those after the key `after`)."""
        query = "SELECT vehicle_id, trip_id, state FROM trip WHERE state IS NOT NULL"
        if after is not None:
            query += " AND (vehicle_id, trip_id) > (?, ?)"
        cursor = self._db.execute(query + " ORDER BY vehicle_id, trip_id", after or ())
        while rows := cursor.fetchmany(1000):
            yield from rows

    def mark(self, point: dict[str, Any]) -> None:
        """Keep with the trips the point the job reached (JSON), replacing any before."""
        self._db.execute("BEGIN")
        self._db.execute("DELETE FROM point")
        self._db.execute("INSERT INTO point VALUES (?)", (json.dumps(point),))
        self._db.execute("COMMIT")

    def point(self) -> dict[str, Any] | None:
        """The point kept by `mark`, if any."""
        row = self._db.execute("SELECT body FROM point").fetchone()
        return None if row is None else dict(json.loads(row[0]))

    def close(self) -> None:
        """Close and delete the file."""
        self._db.close()
        self.path.unlink(missing_ok=True)
