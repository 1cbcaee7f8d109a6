"""Queries and inserts. Repositories flush when they must but never commit."""

from __future__ import annotations

from collections.abc import Collection, Iterator
from typing import Any, cast

from sqlalchemy import Connection, Table, bindparam, func, insert, select, text
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session

from app.db.base import below, utc_now
from app.db.tables import (
    ApiKey,
    CountUpload,
    Quote,
    RiskProfile,
    Tenant,
    Trip,
    Vehicle,
)

#: Any constant (another than the migrations'): serialises the first-tenant bootstrap.
_BOOTSTRAP_LOCK_ID = 7_302_119


def lock_bootstrap(session: Session) -> None:
    """Serialise the transactions that bootstrap the first tenant: PostgreSQL takes an advisory
    lock held to the end of the transaction; on SQLite the write transaction (BEGIN
    IMMEDIATE, `engine.make_write_engine`) is the lock already."""
    if session.get_bind().dialect.name == "postgresql":
        session.execute(text("SELECT pg_advisory_xact_lock(:id)"), {"id": _BOOTSTRAP_LOCK_ID})


def count_tenants(session: Session) -> int:
    return int(session.scalar(select(func.count()).select_from(Tenant)) or 0)


def get_tenant(session: Session, tenant_id: int) -> Tenant:
    return session.get_one(Tenant, tenant_id)


def model_family(connection: Connection, tenant_id: int) -> str:
    """The tenant's model family, as this transaction sees it: it is read per transaction,
    never from a request's `TenantRef`, which may be older than a `PATCH /v1/tenant` (the
    quote path reads it with the active prior and calibration, `versioned.active_for`)."""
    return str(connection.scalar(select(Tenant.model_family).where(Tenant.id == tenant_id)))


def get_tenant_by_name(session: Session, name: str) -> Tenant | None:
    return session.scalar(select(Tenant).where(Tenant.name == name))


# The hot lookups are built once, with bound parameters: building a statement costs more than
# running it on SQLite.
_KEY_WITH_TENANT = (
    select(ApiKey, Tenant)
    .join(Tenant, ApiKey.tenant_id == Tenant.id)
    .where(ApiKey.key_sha256 == bindparam("digest"), ApiKey.revoked_at.is_(None))
)
_VEHICLE = select(Vehicle).where(
    Vehicle.tenant_id == bindparam("tenant_id"), Vehicle.vehicle_id == bindparam("vehicle_id")
)
_VEHICLE_VERSION = select(Vehicle.id, Vehicle.profile_version).where(
    Vehicle.tenant_id == bindparam("tenant_id"), Vehicle.vehicle_id == bindparam("vehicle_id")
)
_VEHICLE_VERSIONS = select(
    Vehicle.tenant_id, Vehicle.vehicle_id, Vehicle.id, Vehicle.profile_version
).where(
    Vehicle.tenant_id.in_(bindparam("tenant_ids", expanding=True)),
    Vehicle.vehicle_id.in_(bindparam("vehicle_ids", expanding=True)),
)
_INSERT_QUOTE = insert(cast(Table, Quote.__table__))
_INSERT_TRIP = insert(cast(Table, Trip.__table__))


def api_key_with_tenant(session: Session, key_sha256: str) -> tuple[ApiKey, Tenant] | None:
    """The unrevoked key with this hash and its tenant."""
    row = session.execute(_KEY_WITH_TENANT, {"digest": key_sha256}).first()
    return None if row is None else (row[0], row[1])


def get_vehicle(session: Session, tenant_id: int, vehicle_id: str) -> Vehicle | None:
    return session.scalar(_VEHICLE, {"tenant_id": tenant_id, "vehicle_id": vehicle_id})


def get_vehicle_version(
    connection: Connection, tenant_id: int, vehicle_id: str
) -> tuple[int, int] | None:
    """The vehicle's primary key and its latest profile version (Core, on the session's
    connection: the quote path skips the ORM's per-statement work)."""
    row = connection.execute(
        _VEHICLE_VERSION, {"tenant_id": tenant_id, "vehicle_id": vehicle_id}
    ).first()
    return None if row is None else (row[0], row[1])


def get_vehicle_versions(
    connection: Connection, keys: Collection[tuple[int, str]]
) -> dict[tuple[int, str], tuple[int, int]]:
    """`get_vehicle_version` for many (tenant, vehicle) keys in one query; unknown keys are
    left out."""
    tenant_ids = sorted({tenant_id for tenant_id, _ in keys})
    vehicle_ids = sorted({vehicle_id for _, vehicle_id in keys})
    rows = connection.execute(
        _VEHICLE_VERSIONS, {"tenant_ids": tenant_ids, "vehicle_ids": vehicle_ids}
    )
    wanted = set(keys)
    return {
        (tenant_id, vehicle_id): (pk, version)
        for tenant_id, vehicle_id, pk, version in rows
        if (tenant_id, vehicle_id) in wanted  # the query's two INs may match more
    }


def vehicle_state_space(session: Session, tenant_id: int, vehicle_id: str) -> dict[str, Any] | None:
    """The stored state space of a vehicle (fixed when it was created), or None if it is new."""
    space: dict[str, Any] | None = session.scalar(
        select(Vehicle.state_space).where(
            Vehicle.tenant_id == tenant_id, Vehicle.vehicle_id == vehicle_id
        )
    )
    return space


def lock_or_create_vehicle(
    session: Session,
    tenant_id: int,
    vehicle_id: str,
    *,
    state_space: dict[str, Any],
    counts: dict[str, Any],
) -> Vehicle:
    """The vehicle row, locked for this transaction, created (with the given state) if new.

    Concurrent first posts for one vehicle both insert-or-ignore, then both lock the one row.
    """
    values = {
        "tenant_id": tenant_id,
        "vehicle_id": vehicle_id,
        "state_space": state_space,
        "counts": counts,
        "profile_version": 0,
        "created_at": utc_now(),
        "updated_at": utc_now(),
    }
    dialect = session.get_bind().dialect.name
    insert = pg_insert if dialect == "postgresql" else sqlite_insert
    session.execute(
        insert(Vehicle)
        .values(**values)
        .on_conflict_do_nothing(index_elements=["tenant_id", "vehicle_id"])
    )
    vehicle = session.scalar(
        select(Vehicle)
        .where(Vehicle.tenant_id == tenant_id, Vehicle.vehicle_id == vehicle_id)
        .with_for_update()
        .execution_options(populate_existing=True)
    )
    assert vehicle is not None
    return vehicle


def get_trip(session: Session, vehicle_pk: int, trip_id: str) -> Trip | None:
    return session.scalar(
        select(Trip).where(Trip.vehicle_pk == vehicle_pk, Trip.trip_id == trip_id)
    )


def recorded_trip_ids(session: Session, vehicle_pk: int, trip_ids: list[str]) -> set[str]:
    """Which of these trips the vehicle has recorded already (queried a thousand at a time)."""
    recorded: set[str] = set()
    for start in range(0, len(trip_ids), 1000):
        recorded.update(
            session.scalars(
                select(Trip.trip_id).where(
                    Trip.vehicle_pk == vehicle_pk, Trip.trip_id.in_(trip_ids[start : start + 1000])
                )
            )
        )
    return recorded


def count_uploads(session: Session, vehicle_pk: int) -> int:
    """How many aggregate count uploads the vehicle has."""
    return int(
        session.scalar(select(func.count()).where(CountUpload.vehicle_pk == vehicle_pk)) or 0
    )


def insert_trips(session: Session, rows: list[dict[str, Any]]) -> None:
    """Record trips with one executemany (trips are never updated once recorded)."""
    if rows:
        session.connection().execute(_INSERT_TRIP, rows)


def get_count_upload(session: Session, vehicle_pk: int, upload_id: str) -> CountUpload | None:
    return session.scalar(
        select(CountUpload).where(
            CountUpload.vehicle_pk == vehicle_pk, CountUpload.upload_id == upload_id
        )
    )


def get_profile(session: Session, vehicle_pk: int, version: int) -> RiskProfile | None:
    return session.scalar(
        select(RiskProfile).where(
            RiskProfile.vehicle_pk == vehicle_pk, RiskProfile.version == version
        )
    )


def latest_profiles(
    session: Session, tenant_id: int, vehicle_ids: list[str], *, chunk: int = 1000
) -> Iterator[tuple[str, dict[str, Any]]]:
    """(vehicle id, latest profile's body) of each of the tenant's vehicles among
    `vehicle_ids` that has one (unknown vehicles, and vehicles without a profile, are left
    out), read `chunk` vehicles at a time: a caller that keeps only what it needs of each
    holds one chunk of bodies at once."""
    for start in range(0, len(vehicle_ids), chunk):
        rows = session.execute(
            select(Vehicle.vehicle_id, RiskProfile.body)
            .join(
                RiskProfile,
                (RiskProfile.vehicle_pk == Vehicle.id)
                & (RiskProfile.version == Vehicle.profile_version),
            )
            .where(
                Vehicle.tenant_id == tenant_id,
                Vehicle.vehicle_id.in_(vehicle_ids[start : start + chunk]),
            )
        )
        for vehicle_id, body in rows:
            yield str(vehicle_id), body


def list_profiles(
    session: Session, vehicle_pk: int, *, before_version: int | None, limit: int
) -> list[RiskProfile]:
    query = select(RiskProfile).where(RiskProfile.vehicle_pk == vehicle_pk)
    if before_version is not None:
        query = query.where(below(RiskProfile.version, before_version))
    return list(session.scalars(query.order_by(RiskProfile.version.desc()).limit(limit)))


def insert_quotes(session: Session, rows: list[dict[str, Any]]) -> None:
    """Insert quotes with one executemany (quotes are never updated: they need no unit of
    work)."""
    if rows:
        session.connection().execute(_INSERT_QUOTE, rows)


def get_quote(session: Session, tenant_id: int, quote_id: str) -> Quote | None:
    return session.scalar(
        select(Quote).where(Quote.tenant_id == tenant_id, Quote.quote_id == quote_id)
    )


def list_quotes(
    session: Session, vehicle_pk: int, *, before_id: int | None, limit: int
) -> list[Quote]:
    query = select(Quote).where(Quote.vehicle_pk == vehicle_pk)
    if before_id is not None:
        query = query.where(below(Quote.id, before_id))
    return list(session.scalars(query.order_by(Quote.id.desc()).limit(limit)))
