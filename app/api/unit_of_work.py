"""The per-request unit of work: one session, authenticated, committed on success."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from fastapi import Request
from sqlalchemy.orm import Session

from app.api.auth import tenant_of
from app.services.tenants import TenantRef


@contextmanager
def unit_of_work(
    request: Request, key: str, *, write: bool = False
) -> Iterator[tuple[Session, TenantRef]]:
    """One unit of work per request: authenticate, then commit on success, roll back on error.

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
        tenant = tenant_of(request, key, session)
        yield session, tenant
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()
