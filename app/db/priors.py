"""Queries of fleet priors, and of the fleet a prior is fitted to. They never commit."""

from __future__ import annotations

from collections.abc import Collection, Iterator
from typing import Any

from sqlalchemy import Connection, bindparam, func, select, update
from sqlalchemy.orm import Session

from app.db.base import below
from app.db.tables import Prior, Tenant, Vehicle


def lock_tenant(session: Session, tenant_id: int) -> None:
    """Serialise a tenant's prior and calibration writes (numbering and activation): a row
    lock on PostgreSQL; SQLite's write transaction (BEGIN IMMEDIATE) is the lock already."""
    session.execute(select(Tenant.id).where(Tenant.id == tenant_id).with_for_update())


def next_version(session: Session, tenant_id: int) -> int:
    latest = session.scalar(select(func.max(Prior.version)).where(Prior.tenant_id == tenant_id))
    return int(latest or 0) + 1


def get_prior(session: Session, tenant_id: int, prior_id: str) -> Prior | None:
    return session.scalar(
        select(Prior).where(Prior.tenant_id == tenant_id, Prior.prior_id == prior_id)
    )


def get_active_prior(session: Session, tenant_id: int) -> Prior | None:
    return session.scalar(select(Prior).where(Prior.tenant_id == tenant_id, Prior.active))


def get_prior_by_pk(session: Session, prior_pk: int) -> Prior | None:
    return session.get(Prior, prior_pk)


def list_priors(
    session: Session, tenant_id: int, *, before_version: int | None, limit: int
) -> list[Prior]:
    query = select(Prior).where(Prior.tenant_id == tenant_id)
    if before_version is not None:
        query = query.where(below(Prior.version, before_version))
    return list(session.scalars(query.order_by(Prior.version.desc()).limit(limit)))


def deactivate_priors(session: Session, tenant_id: int) -> None:
    """No prior of the tenant is active (flushed first, so the partial unique index on the
    active prior never sees two)."""
    session.execute(
        update(Prior).where(Prior.tenant_id == tenant_id, Prior.active).values(active=False)
    )


_ACTIVE_PRIORS = select(Prior.tenant_id, Prior.id).where(
    Prior.tenant_id.in_(bindparam("tenant_ids", expanding=True)), Prior.active
)


def active_prior_pks(connection: Connection, tenant_ids: Collection[int]) -> dict[int, int]:
    """The active prior's primary key of each tenant that has one (one query, Core: the quote
    path reads it with its vehicles)."""
    rows = connection.execute(_ACTIVE_PRIORS, {"tenant_ids": sorted(set(tenant_ids))})
    return {int(tenant_id): int(pk) for tenant_id, pk in rows.tuples()}


def fleet_counts(
    session: Session, tenant_id: int, state_space: dict[str, Any], *, batch_size: int = 1000
) -> Iterator[dict[str, Any]]:
    """The stored counts of the tenant's vehicles under `state_space` (its stored form),
    streamed in batches."""
    query = (
        select(Vehicle.state_space, Vehicle.counts)
        .where(Vehicle.tenant_id == tenant_id)
        .order_by(Vehicle.id)
        .execution_options(yield_per=batch_size)
    )
    for space, counts in session.execute(query):
        if space == state_space:
            yield counts
