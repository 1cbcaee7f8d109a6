"""The batch job queue's queries. Like the other repositories, they never commit."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import Select, or_, select, update
from sqlalchemy.orm import Session

from app.db.tables import BatchJob

LIVE = ("queued", "running")


def _claimable(now: datetime) -> Select[Any]:
    """The oldest job that is queued (and not held back: a queued job's lease_until is when it
    may run again, if set), or running under a lease that ran out."""
    return (
        select(BatchJob)
        .where(
            or_(
                (BatchJob.status == "queued")
                & (BatchJob.lease_until.is_(None) | (BatchJob.lease_until < now)),
                (BatchJob.status == "running") & (BatchJob.lease_until < now),
            )
        )
        .order_by(BatchJob.id)
        .limit(1)
    )


def any_claimable(session: Session, now: datetime) -> bool:
    """Whether a job waits (a plain read: an idle worker takes no lock)."""
    return session.scalar(_claimable(now).with_only_columns(BatchJob.id)) is not None


def lock_claimable(session: Session, now: datetime) -> BatchJob | None:
    """The job to claim, locked (PostgreSQL: FOR UPDATE SKIP LOCKED, so that several workers
    take different jobs; SQLite: the write transaction is the lock)."""
    query = _claimable(now)
    if session.get_bind().dialect.name == "postgresql":
        query = query.with_for_update(skip_locked=True)
    job: BatchJob | None = session.scalar(query)
    return job


def lock_attempt(session: Session, job_pk: int, attempt: int) -> BatchJob | None:
    """The job, locked, if it is running as this attempt."""
    job = session.get(BatchJob, job_pk, with_for_update=True)
    if job is None or job.status != "running" or job.attempts != attempt:
        return None
    return job


def renew_lease(session: Session, job_pk: int, attempt: int, until: datetime) -> bool:
    """Extend the lease of the job running as this attempt; False if it is not."""
    result = session.execute(
        update(BatchJob)
        .where(BatchJob.id == job_pk, BatchJob.attempts == attempt, BatchJob.status == "running")
        .values(lease_until=until)
        .execution_options(synchronize_session=False)
    )
    return bool(result.rowcount)  # type: ignore[attr-defined]


def get_job(session: Session, tenant_id: int, job_id: str) -> BatchJob | None:
    return session.scalar(
        select(BatchJob).where(BatchJob.tenant_id == tenant_id, BatchJob.job_id == job_id)
    )


def get_job_by_idempotency_key(session: Session, tenant_id: int, key: str) -> BatchJob | None:
    return session.scalar(
        select(BatchJob).where(BatchJob.tenant_id == tenant_id, BatchJob.idempotency_key == key)
    )


def live_paths(session: Session) -> list[str]:
    """The upload paths of queued and running jobs."""
    return list(session.scalars(select(BatchJob.path).where(BatchJob.status.in_(LIVE))))
