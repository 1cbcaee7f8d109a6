"""The batch job queue's queries. Like the other repositories, they never commit."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import ColumnElement, Select, func, or_, select, update
from sqlalchemy.orm import Session

from app.db.tables import FLEET_PRIOR, TRIP_LOG, BatchJob, Tenant

LIVE = ("queued", "running")


def _is_claimable(now: datetime) -> ColumnElement[bool]:
    """A job that is queued (and not held back: a queued job's lease_until is when it may run
    again, if set), or running under a lease that ran out."""
    return or_(
        (BatchJob.status == "queued")
        & (BatchJob.lease_until.is_(None) | (BatchJob.lease_until < now)),
        (BatchJob.status == "running") & (BatchJob.lease_until < now),
    )


def _claimable(now: datetime) -> Select[Any]:
    """The job to claim: of the tenants with a claimable job, the one whose job a worker claimed
    least recently (one never served first), and its oldest. So tenants take turns, however
    many jobs each has queued; within a tenant, jobs run in the order they came."""
    return (
        select(BatchJob)
        .join(Tenant, Tenant.id == BatchJob.tenant_id)
        .where(_is_claimable(now))
        .order_by(Tenant.batch_claimed_at.asc().nulls_first(), BatchJob.id)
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
        query = query.with_for_update(skip_locked=True, of=BatchJob)
    job: BatchJob | None = session.scalar(query)
    return job


def mark_claimed(session: Session, tenant_id: int, now: datetime) -> None:
    """The tenant was served now: its turn goes to the back."""
    session.execute(update(Tenant).where(Tenant.id == tenant_id).values(batch_claimed_at=now))


def others_waiting(session: Session, tenant_id: int, now: datetime) -> bool:
    """Whether another tenant has a claimable job (a plain read)."""
    waiting = select(BatchJob.id).where(_is_claimable(now), BatchJob.tenant_id != tenant_id)
    return session.scalar(waiting.limit(1)) is not None


def lock_tenant_queue(session: Session, tenant_id: int) -> None:
    """Lock the tenant's row (PostgreSQL; SQLite's write transaction is the lock), so that its
    uploads are admitted one at a time against its queue's limits."""
    if session.get_bind().dialect.name == "postgresql":
        session.execute(select(Tenant.id).where(Tenant.id == tenant_id).with_for_update())


def queued_uploads(session: Session, tenant_id: int) -> tuple[int, int]:
    """How many uploads of the tenant are queued or running, and their bytes (as sent)."""
    count, size = session.execute(
        select(func.count(BatchJob.id), func.coalesce(func.sum(BatchJob.size_bytes), 0)).where(
            BatchJob.tenant_id == tenant_id,
            BatchJob.kind == TRIP_LOG,
            BatchJob.status.in_(LIVE),
        )
    ).one()
    return int(count), int(size)


def live_prior_job(session: Session, tenant_id: int) -> BatchJob | None:
    """The tenant's fleet-prior job that is queued or running, if any."""
    return session.scalar(
        select(BatchJob)
        .where(
            BatchJob.tenant_id == tenant_id,
            BatchJob.kind == FLEET_PRIOR,
            BatchJob.status.in_(LIVE),
        )
        .limit(1)
    )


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


def get_job(session: Session, tenant_id: int, job_id: str, kind: str = TRIP_LOG) -> BatchJob | None:
    return session.scalar(
        select(BatchJob).where(
            BatchJob.tenant_id == tenant_id, BatchJob.job_id == job_id, BatchJob.kind == kind
        )
    )


def get_job_by_idempotency_key(session: Session, tenant_id: int, key: str) -> BatchJob | None:
    return session.scalar(
        select(BatchJob).where(BatchJob.tenant_id == tenant_id, BatchJob.idempotency_key == key)
    )


def live_paths(session: Session) -> list[str]:
    """The upload paths of queued and running jobs."""
    return list(
        session.scalars(
            select(BatchJob.path).where(BatchJob.kind == TRIP_LOG, BatchJob.status.in_(LIVE))
        )
    )
