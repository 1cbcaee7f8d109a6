"""The per-request unit of work: one session, committed on success."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TypeVar

from fastapi import Request
from sqlalchemy.orm import Session

R = TypeVar("R")


@contextmanager
def unit_of_work(request: Request, *, write: bool = False) -> Iterator[Session]:
    """One unit of work per request: commit on success, roll back on error.

    The request was authenticated before (`deps.TenantDep`, in a read session of its own), and
    its body is decoded before a writing unit opens: on SQLite a writing unit holds the
    database's one write lock, for every worker, from its first statement to its commit.

    Handlers are coroutines that run it inline and return inside it, so the commit happens
    before the response is sent: a client never sees a success whose data was not stored.
    Nothing in it awaits, so a worker's requests run their transactions one after another;
    concurrency comes from more workers (processes), which the row locks (PostgreSQL) and
    BEGIN IMMEDIATE (SQLite) keep correct. Running handlers in the thread pool instead was
    measured at half the quote throughput (thread hops and GIL hand-offs cost more than the
    short database waits they would overlap), and is why session and tenant are not
    dependencies either. Quotes share theirs in a group commit (services.group_commit).
    `write` marks a transaction that will write: on SQLite it takes the write lock at its
    start, so that no read-modify-write loses an update.
    """
    state = request.app.state
    session: Session = (state.write_sessions if write else state.sessions)()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


async def read_in_a_thread(request: Request, read: Callable[[Session], R]) -> R:
    """`read(session)` in a read unit of work on a worker thread, for a read whose work grows
    with what it reads, not with the request: a page of 200 large items, or their posterior's
    credibility, took up to seconds on the event loop. Its work is many short calls (a row's
    parse, a rule's array step), between which the GIL goes back to the loop, so the loop runs
    on meanwhile; a single long call would hold it all the same, which is why a page is written
    an item at a time (`responses.page_response`)."""

    def unit() -> R:
        with unit_of_work(request) as session:
            return read(session)

    return await asyncio.to_thread(unit)
