"""Where transactions end: a request's unit of work (one session, committed on success), and the
modules that may commit outside one, each for its reason."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TypeVar

from fastapi import Request
from sqlalchemy.orm import Session

R = TypeVar("R")

#: The modules that begin and commit transactions of their own, outside a request's unit of
#: work, and why (tests/app/test_transactions.py holds the code to this list).
OWN_TRANSACTIONS = {
    "app.cli": "an operator's command (create-tenant) has no request",
    "app.main": "start-up bootstraps the first tenant before any request",
    "app.worker": "the batch worker's sweep reads the live uploads, between jobs",
    "app.services.group_commit": "quotes that arrive together share one transaction",
    "app.services.idempotency": "expired records are pruned in the background",
    "app.services.job_queue": "a job's claim, progress, lease and end each commit at once, so "
    "that another worker sees them",
    "app.services.batches": "a batch attempt reads its job in a transaction of its own",
    "app.services.batch_apply": "a batch applies each vehicle's trips in a transaction of its "
    "own, so that a crash loses at most one group",
    "app.services.prior_jobs": "a fleet prior's job reads its fleet, then stores its prior and "
    "ends the job in one write",
}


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
    BEGIN IMMEDIATE (SQLite) keep correct. Handlers do not run in the thread pool, and session
    and tenant are not dependencies, because thread hops cost more than the short database
    waits they would overlap (docs/service.md, Concurrency and performance). Quotes share
    theirs in a group commit (services.quote_commits).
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
    with what it reads, not with the request (a page of large items, or their posterior's
    credibility). Its work is many short calls, between which the GIL goes back to the loop, so
    the loop runs on meanwhile; a single long call would hold it all the same, which is why a
    page is written an item at a time (`responses.page_response`)."""

    def unit() -> R:
        with unit_of_work(request) as session:
            return read(session)

    return await asyncio.to_thread(unit)
