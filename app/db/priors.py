"""The fleet a prior is fitted to (the priors themselves: `app.db.versioned`)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.tables import Vehicle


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
