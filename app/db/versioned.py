"""Queries of a tenant's versioned records, priors and calibrations: numbered per tenant, never
changed but for `active`, at most one active (a partial unique index says so). They never
commit."""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass
from typing import TypeVar

from sqlalchemy import Connection, Select, bindparam, func, literal, select, union_all, update
from sqlalchemy.orm import InstrumentedAttribute, Session

from app.db.base import below
from app.db.tables import Calibration, Prior, Tenant

Record = TypeVar("Record", Prior, Calibration)


def _public_id(model: type[Prior] | type[Calibration]) -> InstrumentedAttribute[str]:
    return Prior.prior_id if model is Prior else Calibration.calibration_id


def lock_tenant(session: Session, tenant_id: int) -> None:
    """Serialise a tenant's writes of these records (numbering and activation): a row lock on
    PostgreSQL; SQLite's write transaction (BEGIN IMMEDIATE) is the lock already."""
    session.execute(select(Tenant.id).where(Tenant.id == tenant_id).with_for_update())


def next_version(session: Session, model: type[Record], tenant_id: int) -> int:
    latest = session.scalar(select(func.max(model.version)).where(model.tenant_id == tenant_id))
    return int(latest or 0) + 1


def get(session: Session, model: type[Record], tenant_id: int, public_id: str) -> Record | None:
    """The tenant's record with this id (`prior_id` or `calibration_id`)."""
    return session.scalar(
        select(model).where(model.tenant_id == tenant_id, _public_id(model) == public_id)
    )


def get_active(session: Session, model: type[Record], tenant_id: int) -> Record | None:
    return session.scalar(select(model).where(model.tenant_id == tenant_id, model.active))


def get_by_pk(session: Session, model: type[Record], pk: int) -> Record | None:
    return session.get(model, pk)


def list_versions(
    session: Session,
    model: type[Record],
    tenant_id: int,
    *,
    before_version: int | None,
    limit: int,
) -> list[Record]:
    """The tenant's records, newest first, below a version."""
    query = select(model).where(model.tenant_id == tenant_id)
    if before_version is not None:
        query = query.where(below(model.version, before_version))
    return list(session.scalars(query.order_by(model.version.desc()).limit(limit)))


def deactivate(session: Session, model: type[Record], tenant_id: int) -> None:
    """None of the tenant's records is active (run before another is made active, so the
    partial unique index on the active one never sees two)."""
    session.execute(
        update(model).where(model.tenant_id == tenant_id, model.active).values(active=False)
    )


def activate(session: Session, row: Record) -> None:
    """Make `row` its tenant's active record (the one active before is no longer); the caller
    holds the tenant's lock (`lock_tenant`)."""
    if not row.active:
        model: type[Record] = type(row)
        deactivate(session, model, row.tenant_id)
        row.active = True
        session.flush()


@dataclass(frozen=True, slots=True)
class Active:
    """What a tenant prices with now: its active prior and calibration (primary keys, None
    where it has none) and its model family."""

    prior_pk: int | None
    calibration_pk: int | None
    model_family: str


def _active_of(model: type[Record], kind: str) -> Select[int, int, str]:
    return select(model.tenant_id, model.id, literal(kind)).where(
        model.tenant_id.in_(bindparam("tenant_ids", expanding=True)), model.active
    )


#: Built once (building a statement costs more than running it on SQLite): one query for the
#: active prior, the active calibration and the model family of every tenant asked for. The
#: tenant's own row carries its family where the others carry their kind.
_ACTIVE = union_all(
    _active_of(Prior, "prior"),
    _active_of(Calibration, "calibration"),
    select(Tenant.id, Tenant.id, Tenant.model_family).where(
        Tenant.id.in_(bindparam("tenant_ids", expanding=True))
    ),
)


def active_for(connection: Connection, tenant_ids: Collection[int]) -> dict[int, Active]:
    """Each tenant's `Active`, in one query (Core: the quote path reads it with its
    vehicles). A tenant id that does not exist is left out."""
    pks: dict[int, tuple[int | None, int | None]] = dict.fromkeys(tenant_ids, (None, None))
    families: dict[int, str] = {}
    for row in connection.execute(_ACTIVE, {"tenant_ids": sorted(pks)}):
        tenant_id, pk, kind = row[0], row[1], row[2]
        prior, calibration = pks[tenant_id]
        if kind == "prior":
            pks[tenant_id] = (pk, calibration)
        elif kind == "calibration":
            pks[tenant_id] = (prior, pk)
        else:
            families[tenant_id] = kind
    return {
        tenant_id: Active(*pks[tenant_id], model_family=family)
        for tenant_id, family in families.items()
    }
