"""A vehicle's summed counts: its row locked (a new one created), counts added, its profile
refitted. A single post and a batch job's groups (`ingest`, `batch_apply`) both add through it.
"""

from __future__ import annotations

from sqlalchemy.orm import Session

from app.db import repositories
from app.db.base import utc_now
from app.db.tables import Vehicle
from app.errors import FieldIssue, InvalidInputError
from app.schemas.profiles import ProfileOut
from app.services import profiles
from app.services.state_spaces import space_to_json
from app.services.stored_counts import counts_from_json, counts_to_json
from models import StateSpace, TransitionCounts

#: A vehicle's summed counts stay below this (int64 holds 2**63 - 1).
MAX_TOTAL = 2**62


def lock_vehicle(session: Session, tenant_id: int, vehicle_id: str, space: StateSpace) -> Vehicle:
    """The vehicle row, locked for the transaction; a new vehicle gets `space` and no counts."""
    return repositories.lock_or_create_vehicle(
        session,
        tenant_id,
        vehicle_id,
        state_space=space_to_json(space),
        counts=counts_to_json(TransitionCounts.zeros(space)),
    )


def add_counts(session: Session, vehicle: Vehicle, counts: TransitionCounts) -> ProfileOut:
    """Add counts to the (locked) vehicle's and refit: its next profile version."""
    stored = counts_from_json(counts.space, vehicle.counts)
    largest = int(stored.matrix.max()) + int(counts.matrix.max())
    if largest > MAX_TOTAL or stored.n_frames + counts.n_frames > MAX_TOTAL:
        raise InvalidInputError(
            "transition_counts: the vehicle's totals would exceed 2**62",
            [FieldIssue("transition_counts", "the vehicle's totals would overflow")],
        )
    total = stored + counts
    vehicle.counts = counts_to_json(total)
    vehicle.updated_at = utc_now()
    return profiles.refit(session, vehicle)


def latest_profile(session: Session, vehicle: Vehicle) -> ProfileOut:
    """The vehicle's latest profile (what a replayed post answers with)."""
    row = repositories.get_profile(session, vehicle.id, vehicle.profile_version)
    assert row is not None
    return ProfileOut.model_validate(row.body)
