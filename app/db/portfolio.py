"""The queries of a tenant's book (`services.portfolio`): counts, sums and order statistics, all
computed by the database over the listing columns (migration 0009), so that what the service
holds does not grow with the book."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from sqlalchemy import and_, case, func, or_, select
from sqlalchemy.orm import Session
from sqlalchemy.sql import Subquery

from app.db.tables import Quote, Vehicle


@dataclass(frozen=True, slots=True)
class VehicleCounts:
    """The tenant's vehicles, and those of them with a profile."""

    vehicles: int
    with_profile: int


def vehicle_counts(session: Session, tenant_id: int) -> VehicleCounts:
    row = session.execute(
        select(
            func.count(Vehicle.id),
            func.count(case((Vehicle.profile_version > 0, Vehicle.id))),
        ).where(Vehicle.tenant_id == tenant_id)
    ).one()
    return VehicleCounts(int(row[0]), int(row[1]))


def _latest_quotes(tenant_id: int) -> Subquery:
    """The id of each of the tenant's vehicles' latest quote (the highest: ids grow with
    issue), from the index (tenant_id, vehicle_pk, id) alone."""
    return (
        select(func.max(Quote.id).label("id"))
        .where(Quote.tenant_id == tenant_id, Quote.vehicle_pk.is_not(None))
        .group_by(Quote.vehicle_pk)
        .subquery("latest")
    )


@dataclass(frozen=True, slots=True)
class LatestGroup:
    """The vehicles whose latest quote states one exposure basis and one pricing basis."""

    basis: str
    pricing_basis: str
    vehicles: int
    with_frequency: int
    frequency_sum: float | None
    """The sum of their frequencies (None: none has one)."""


def latest_groups(session: Session, tenant_id: int) -> list[LatestGroup]:
    """The vehicles' latest quotes grouped by (basis, pricing_basis): their number, how many
    state a frequency, and its sum."""
    latest = _latest_quotes(tenant_id)
    rows = session.execute(
        select(
            Quote.basis,
            Quote.pricing_basis,
            func.count(Quote.id),
            func.count(Quote.frequency),
            func.sum(Quote.frequency),
        )
        .join(latest, Quote.id == latest.c.id)
        .group_by(Quote.basis, Quote.pricing_basis)
    )
    return [
        LatestGroup(
            str(basis),
            str(pricing),
            int(n),
            int(with_frequency),
            None if total is None else float(total),
        )
        for basis, pricing, n, with_frequency, total in rows
    ]


def ranked_frequencies(
    session: Session, tenant_id: int, ranks: Mapping[str, Sequence[int]]
) -> dict[tuple[str, int], float]:
    """The frequencies at the given ranks (1: the smallest) among the vehicles' latest quotes
    of each exposure basis that states one: order statistics, by one sort in the database
    (a window function, which SQLite and PostgreSQL both have)."""
    wanted = {basis: sorted(set(found)) for basis, found in ranks.items() if found}
    if not wanted:
        return {}
    latest = _latest_quotes(tenant_id)
    ranked = (
        select(
            Quote.basis.label("basis"),
            Quote.frequency.label("frequency"),
            func.row_number()
            .over(partition_by=Quote.basis, order_by=(Quote.frequency, Quote.id))
            .label("rank"),
        )
        .join(latest, Quote.id == latest.c.id)
        .where(Quote.frequency.is_not(None))
        .subquery("ranked")
    )
    rows = session.execute(
        select(ranked.c.basis, ranked.c.rank, ranked.c.frequency).where(
            or_(
                *(
                    and_(ranked.c.basis == basis, ranked.c.rank.in_(found))
                    for basis, found in wanted.items()
                )
            )
        )
    )
    return {(str(basis), int(rank)): float(value) for basis, rank, value in rows}


def new_vehicle_quotes(session: Session, tenant_id: int) -> int:
    """How many of the tenant's quotes were issued for a vehicle it did not have
    (`new_vehicle`: no vehicle row)."""
    count = session.scalar(
        select(func.count(Quote.id)).where(Quote.tenant_id == tenant_id, Quote.vehicle_pk.is_(None))
    )
    return int(count or 0)
