"""The fleet a prior is fitted to (the priors themselves: `app.db.versioned`)."""

from __future__ import annotations

from sqlalchemy import Text, cast, func, select
from sqlalchemy.orm import Session

from app.db.tables import TripSums, Vehicle


def fleet_size(session: Session, tenant_id: int) -> int:
    """How many vehicles the tenant has (under any state space)."""
    count = session.scalar(select(func.count(Vehicle.id)).where(Vehicle.tenant_id == tenant_id))
    return int(count or 0)


def fleet_texts(session: Session, tenant_id: int) -> list[tuple[str, str, str | None]]:
    """Each of the tenant's vehicles' state space, counts and trip moments as stored (None: no
    trips recorded, as for a vehicle fed by state counts), JSON text not decoded: whoever fits
    the prior decodes them (`services.priors.fit_fleet`, in another process when a request fits
    it)."""
    query = (
        select(
            cast(Vehicle.state_space, Text),
            cast(Vehicle.counts, Text),
            cast(TripSums.moments, Text),
        )
        .outerjoin(TripSums, TripSums.vehicle_pk == Vehicle.id)
        .where(Vehicle.tenant_id == tenant_id)
        .order_by(Vehicle.id)
    )
    return [(space, counts, moments) for space, counts, moments in session.execute(query)]
