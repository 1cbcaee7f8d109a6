"""Quotes issued in group commits (`group_commit`): each request's unit of work, and what the
units of one transaction share.

A transaction reads its quotes' vehicles and tenants' active versions ahead, for all of them at
once (`quotes.ReadAhead`), and inserts their rows with one executemany before it commits. A
unit prices its quote before it writes anything, so any error up to then (an unknown vehicle,
a vehicle not priceable, a reused Idempotency-Key, figures to compute off the loop) is its
request's answer alone: `Refused`, and its neighbours go on.
"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from app.db import repositories
from app.errors import ServiceError
from app.responses import Answer
from app.schemas.quotes import QuoteRequest
from app.services import posteriors, quotes
from app.services.group_commit import GroupCommit, Refused
from app.services.idempotency import Idempotency
from app.services.tenants import TenantRef


@dataclass(slots=True)
class _Transaction:
    """One group's transaction: its session, what it read ahead and the quote rows to insert."""

    session: Session
    ahead: quotes.ReadAhead
    rows: list[dict[str, Any]] = field(default_factory=list)


class QuoteCommits:
    """The app's group commit of quotes (one per process, on its event loop)."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self._commits = GroupCommit(sessions, prepare=self._begin, before_commit=self._insert)
        self._transaction: _Transaction | None = None

    @property
    def groups(self) -> int:
        """How many groups ran (for benchmarks)."""
        return self._commits.groups

    @property
    def units(self) -> int:
        """How many quotes they held."""
        return self._commits.units

    def issue(
        self,
        tenant: TenantRef,
        request: QuoteRequest,
        idempotency: Idempotency,
        *,
        loop_share: int | None,
    ) -> asyncio.Future[Answer]:
        """Issue the quote in the next group: its answer (or a replay), once committed.
        `loop_share`: the posterior work it may do on the event loop (`posteriors.loop_share`;
        None: no bound, as in a thread)."""

        def unit(session: Session) -> Answer | Refused:
            return self._unit(session, tenant, request, idempotency, loop_share)

        # In the order of their idempotency records' keys, the only rows a quote locks.
        return self._commits.submit(
            unit,
            needs=(tenant.id, request.vehicle_id),
            order=f"{tenant.id}:{idempotency.key or ''}",
        )

    def _unit(
        self,
        session: Session,
        tenant: TenantRef,
        request: QuoteRequest,
        idempotency: Idempotency,
        loop_share: int | None,
    ) -> Answer | Refused:
        transaction = self._current(session)
        share = (
            posteriors.loop_share(loop_share)
            if loop_share is not None
            else contextlib.nullcontext()
        )
        try:
            with share:
                replayed = idempotency.replay(session, tenant)
                if replayed is not None:
                    return replayed
                quote = quotes.issue_quote(session, tenant, request, transaction.ahead)
        except (ServiceError, quotes.QuoteOffTheLoop) as exc:
            return Refused(exc)  # nothing written: the group goes on without it
        transaction.rows.append(quote.row)
        headers = {"Location": f"/v1/quotes/{quote.quote_id}"}
        return idempotency.store(session, tenant, Answer(201, quote.body, headers))

    def _begin(self, session: Session, needs: list[tuple[int, str]]) -> None:
        self._transaction = _Transaction(session, quotes.ReadAhead.of(session, needs))

    def _insert(self, session: Session) -> None:
        repositories.insert_quotes(session, self._current(session).rows)

    def _current(self, session: Session) -> _Transaction:
        """The transaction `session` is in: `GroupCommit` runs a transaction's `prepare`, its
        units and its `before_commit` one after another on the loop, before the next begins."""
        transaction = self._transaction
        assert transaction is not None
        assert transaction.session is session
        return transaction
