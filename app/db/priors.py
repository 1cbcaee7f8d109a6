"""The fleet a prior is fitted to (the priors themselves: `app.db.versioned`)."""

from __future__ import annotations

from sqlalchemy import Text, cast, func, select
from sqlalchemy.orm import Session

from app.db.tables import Vehicle


def fleet_size(session: Session, tenant_id: int) -> int:
    """How many vehicles the tenant has (under any state space)."""
    count = session.scalar(select(func.count(Vehicle.id)).where(Vehicle.tenant_id == tenant_id))
    return int(count or 0)


def fleet_texts(session: Session, tenant_id: int) -> list[tuple[str, str]]:
    """Each of the tenant's vehicles' state space and counts as stored, JSON text not decoded:
    whoever fits the prior decodes them (`services.priors.fit_fleet`, in another process when
    a request fits it)."""
    query = (
        select(cast(Vehicle.state_space, Text), cast(Vehicle.counts, Text))
        .where(Vehicle.tenant_id == tenant_id)
        .order_by(Vehicle.id)
    )
    return [(space, counts) for space, counts in session.execute(query)]
