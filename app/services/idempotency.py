"""Idempotency-Key: a retried POST gets the response the first one got, and counts nothing twice.

A request with a key is identified by a SHA-256 of its method, path, query (its pairs sorted,
so that their order does not matter but every one does: `?activate=true` is another request)
and body. Inside the request's unit of work, `Idempotency.respond` answers with the stored
response of an earlier request with the same key and the same hash (marked `Idempotent-Replayed:
true`), refuses the key with another request (422), or produces the answer and stores it with
the unit's other writes: both commit or neither does. Two requests racing with one key:
the second insert fails on the unique (tenant, key) and is a 409 ("being processed; retry
it"), whose retry is a replay. Keys are scoped to the tenant.

A record is replayed for `RISKPRICING_IDEMPOTENCY_TTL_S` after it was stored; then the key is
free again, and `prune_expired_forever` deletes such records in the background so that the
table does not grow for ever.
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import timedelta
from urllib.parse import quote

from pydantic import BaseModel
from sqlalchemy.orm import Session, sessionmaker

from app.db import idempotency as records
from app.db.base import utc_now
from app.db.tables import IdempotencyRecord
from app.errors import ConflictError, FieldIssue, InvalidInputError
from app.responses import Answer, json_bytes
from app.services.tenants import TenantRef

log = logging.getLogger("riskpricing")


def request_digest(method: str, path: str, query: Iterable[tuple[str, str]]) -> hashlib._Hash:
    """A SHA-256 of a request's method, path and sorted query pairs, for its body to be added
    to (at once, or chunk by chunk as it streams)."""
    pairs = "&".join(
        f"{quote(name, safe='')}={quote(value, safe='')}" for name, value in sorted(query)
    )
    # Without a query the identity is the one stored before queries counted, so that a record
    # written then still replays.
    target = f"{path}?{pairs}" if pairs else path
    return hashlib.sha256(f"{method} {target}\n".encode())


@dataclass(frozen=True)
class Idempotency:
    """The Idempotency-Key of a POST (None: the request has none) and a hash of the request."""

    key: str | None
    request_sha256: str
    #: How long a stored response is replayed (RISKPRICING_IDEMPOTENCY_TTL_S); after it the
    #: key is free again, as if never used.
    lifetime_s: float

    @property
    def _lifetime(self) -> timedelta:
        return timedelta(seconds=self.lifetime_s)

    def respond(
        self,
        session: Session,
        tenant: TenantRef,
        produce: Callable[[], tuple[int, BaseModel | bytes, dict[str, str]]],
    ) -> Answer:
        """The stored answer of an earlier identical request, or a new one, stored.

        Same key and same request: the stored answer. Same key, another request: 422.
        `produce` gives the status, the body (a model, or its JSON written already) and the
        headers.
        """
        replayed = self.replay(session, tenant)
        if replayed is not None:
            return replayed
        status, content, headers = produce()
        body = json_bytes(content) if isinstance(content, BaseModel) else content
        return self.store(session, tenant, Answer(status, body, headers))

    def replay(self, session: Session, tenant: TenantRef) -> Answer | None:
        """The stored answer of an earlier request with this key and hash, marked replayed;
        None for a new key (or one whose record expired, deleted now); a 422 for a key used
        with another request."""
        if self.key is None:
            return None
        record = records.get_record(session, tenant.id, self.key)
        if record is not None and record.created_at < utc_now() - self._lifetime:
            records.delete_record(session, record)  # expired: the key is new again
            return None
        if record is None:
            return None
        if record.request_sha256 != self.request_sha256:
            raise InvalidInputError(
                "Idempotency-Key was used before with a different request",
                [FieldIssue("Idempotency-Key", "reused with a different request")],
            )
        return Answer(
            record.status_code, record.body, {**record.headers, "Idempotent-Replayed": "true"}
        )

    def store(self, session: Session, tenant: TenantRef, answer: Answer) -> Answer:
        """Store the answer under the key, with the unit's other writes (a 409 if a concurrent
        request with the key stored its own first); the answer."""
        if self.key is not None:
            stored = IdempotencyRecord(
                tenant_id=tenant.id,
                key=self.key,
                request_sha256=self.request_sha256,
                status_code=answer.status,
                headers=answer.headers,
                body=answer.body,
            )
            if not records.add_record(session, stored):
                raise ConflictError(
                    "a request with this Idempotency-Key is being processed; retry it",
                    [FieldIssue("Idempotency-Key", "in use by a concurrent request")],
                )
        return answer


def prune_expired(session: Session, lifetime_s: float, *, limit: int = 10_000) -> int:
    """Delete up to `limit` records older than `lifetime_s`; how many were deleted."""
    return records.delete_older_than(session, utc_now() - timedelta(seconds=lifetime_s), limit)


async def prune_expired_forever(write_sessions: sessionmaker[Session], lifetime_s: float) -> None:
    """Delete expired records every tenth of their lifetime (at most every 10 minutes), in a
    transaction of its own in a thread, until cancelled (at shutdown). A failure (the database
    away) is logged and tried again at the next round: the records only wait longer."""
    period_s = min(600.0, max(1.0, lifetime_s / 10))

    def prune_once() -> int:
        with write_sessions.begin() as session:
            return prune_expired(session, lifetime_s)

    while True:
        await asyncio.sleep(period_s)
        try:
            await asyncio.to_thread(prune_once)
        except Exception:
            log.warning("pruning expired idempotency records failed", exc_info=True)
