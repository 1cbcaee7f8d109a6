"""Where a batch job given back goes on: the scratch file of the attempt that gave it back,
kept beside the upload with the point that attempt reached.

An attempt gives its job back only at a save (`services.batches`: the service is stopping, or
another tenant's job is waiting), where everything it has counted is in its scratch store (its
open trips are suspended there first). `keep` writes the point into the store (the rows
counted, or the last trip applied; the progress and error report as of then; the settings the
counts depend on), makes the file durable and renames it `uploads.resume_path`. Only then is
the job released, so a released job's point is always whole.

`take` is the next attempt's, in whichever process claims the job: it renames the newest such
file to a scratch file of its own and goes on from its point. Rows before the point are read
again but not counted; trips applied before it are not looked at. A file taken is that
attempt's alone: if the attempt dies, the next finds no point (or an older one, whole as well,
kept by an attempt that had been taken over) and starts over, as after any crash. Either way
no row is counted twice, and `batch_apply` skips trips already recorded whatever the point. A
point counted under other settings (another state space or density bin), or a file that does
not read as one, is not taken.
"""

from __future__ import annotations

import os
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from app.services.trip_store import Key, TripStore
from app.services.uploads import (
    delete_scratch,
    fsync_directory,
    resume_path,
    resume_paths,
    scratch_path,
)


@dataclass(frozen=True)
class Point:
    """How far an attempt got: counting, through the file's first `rows` rows; applying,
    through trip `after` (in the store's order; None: none yet). With the attempt's progress
    and error report as of then."""

    phase: Literal["read", "apply"]
    rows: int
    progress: dict[str, Any]
    errors: list[dict[str, Any]] = field(default_factory=list)
    after: Key | None = None


def keep(
    store: TripStore, upload: Path, attempt: int, point: Point, counting: dict[str, Any]
) -> None:
    """Keep the store, with `point` (and `counting`, what its counts depend on), as the file
    the job's next attempt resumes from. The store stays open, for `take_back`; it writes
    nothing more unless taken back."""
    store.mark(
        {
            "phase": point.phase,
            "rows": point.rows,
            "after": None if point.after is None else list(point.after),
            "progress": point.progress,
            "errors": point.errors,
            "counting": counting,
        }
    )
    descriptor = os.open(store.path, os.O_RDONLY)  # what SQLite has written (it commits as
    try:  # it goes, unsynced) is made durable
        os.fsync(descriptor)
    finally:
        os.close(descriptor)
    store.path.rename(resume_path(upload, attempt))
    fsync_directory(upload.parent)


def take_back(store: TripStore, upload: Path, attempt: int) -> bool:
    """Take back the point this attempt kept, if no other attempt has taken it: the store
    goes on where it was."""
    try:
        resume_path(upload, attempt).rename(store.path)
    except FileNotFoundError:
        return False
    return True


def take(upload: Path, counting: dict[str, Any]) -> tuple[TripStore, Point] | None:
    """The newest point kept for this upload's job, with its store, now this attempt's; None
    (and every scratch file of the job deleted) if there is none to take."""
    for kept in resume_paths(upload):
        mine = scratch_path(upload)
        try:
            kept.rename(mine)
        except FileNotFoundError:  # taken by another attempt meanwhile
            continue
        try:
            store = TripStore(mine, reopen=True)
            marked = store.point()
        except sqlite3.DatabaseError:  # not whole after all (the machine died): not taken
            break
        if marked is None or marked.pop("counting") != counting:
            store.close()
            break
        delete_scratch(upload, but=mine)
        after = marked.pop("after")
        return store, Point(**marked, after=None if after is None else (after[0], after[1]))
    delete_scratch(upload)
    return None
