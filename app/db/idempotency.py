"""The stored responses of requests made with an Idempotency-Key. Never commits."""

from __future__ import annotations

from sqlalchemy import select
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
