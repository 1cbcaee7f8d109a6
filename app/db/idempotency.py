"""The stored responses of requests made with an Idempotency-Key. Never commits."""

from __future__ import annotations

from datetime import datetime
from typing import Any, cast

from sqlalchemy import delete, select
from sqlalchemy.engine import CursorResult
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.db.tables import IdempotencyRecord


def get_record(session: Session, tenant_id: int, key: str) -> IdempotencyRecord | None:
    return session.scalar(
        select(IdempotencyRecord).where(
            IdempotencyRecord.tenant_id == tenant_id, IdempotencyRecord.key == key
        )
    )


def add_record(session: Session, record: IdempotencyRecord) -> bool:
    """Insert the record now (a flush); False if the key is taken meanwhile (a concurrent
    request with it inserted its own first)."""
    session.add(record)
    try:
        session.flush()
    except IntegrityError:
        return False
    return True


def delete_record(session: Session, record: IdempotencyRecord) -> None:
    """Delete one record now (a flush), so that its key can be inserted again."""
    session.delete(record)
    session.flush()


def delete_older_than(session: Session, cutoff: datetime, limit: int) -> int:
    """Delete up to `limit` records stored before `cutoff` (the oldest first, by id)."""
    oldest = (
        select(IdempotencyRecord.id)
        .where(IdempotencyRecord.created_at < cutoff)
        .order_by(IdempotencyRecord.id)
        .limit(limit)
    )
    result = session.execute(
        delete(IdempotencyRecord).where(IdempotencyRecord.id.in_(oldest.scalar_subquery()))
    )
    return cast(CursorResult[Any], result).rowcount
