"""A vehicle's trip history in bounded space (`models.trip_history`): kept with its trips, read
by the fit route's drift.

Both paths that record trips, a single post (`ingest.post_trip`) and a batch job's group
(`batch_apply`), call `record_trips` in the transaction that inserts them, under the vehicle's
lock, once the duplicates are left out: so the sums and checkpoints count each trip once, in
the order of the trips' primary keys, and a transaction rolled back (a failed group, a crash)
leaves none of it. A transaction reads and writes the vehicle's `trip_sums` row, inserts the
checkpoints `TripHistory.advance` hands out (none or two for most trips) and deletes those the
older half has passed, so a vehicle holds a few dozen checkpoints whatever its trips.

The fit route reads the totals, their moments and the one checkpoint it cuts at
(`recorded_trips`): two rows and (D+3)^2 counts each, however many trips the vehicle has.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session

from app.db import trip_history
from app.db.trip_history import StoredCheckpoint, StoredSums
from app.services.count_records import pack_counts, unpack_counts
from app.services.stored_counts import moments_from_json, moments_to_json
from models import (
    Checkpoint,
    PartMoments,
    StateSpace,
    TripHalves,
    TripHistory,
    halves_at,
    older_half_threshold,
)


def history_of(sums: StoredSums | None, n_states: int) -> TripHistory:
    """A vehicle's history from its stored sums (none: no trips yet)."""
    if sums is None:
        return TripHistory.empty(n_states)
    return TripHistory(
        n_trips=sums.n_trips,
        transitions=sums.transitions,
        counts=unpack_counts(sums.counts, n_states),
        moments=moments_from_json(sums.moments),
    )


def stored_sums(history: TripHistory) -> StoredSums:
    """A history's totals and moments as a `trip_sums` row."""
    (counts,) = pack_counts(history.counts[np.newaxis])
    return StoredSums(
        n_trips=history.n_trips,
        transitions=history.transitions,
        counts=counts,
        moments=moments_to_json(history.moments),
    )


def stored_checkpoints(checkpoints: list[Checkpoint]) -> list[StoredCheckpoint]:
    """Checkpoints as `drift_checkpoints` rows."""
    if not checkpoints:
        return []
    packed = pack_counts(np.array([checkpoint.counts for checkpoint in checkpoints]))
    return [
        StoredCheckpoint(checkpoint.n_trips, checkpoint.transitions, record)
        for checkpoint, record in zip(checkpoints, packed, strict=True)
    ]


def record_trips(
    session: Session, vehicle_pk: int, space: StateSpace, matrices: NDArray[np.int64]
) -> None:
    """Append trips (their counts, m x (D+3) x (D+3), in the order their rows were inserted)
    to the vehicle's history, in the caller's transaction, which holds the vehicle's lock."""
    before = history_of(trip_history.get_sums(session, vehicle_pk), space.n_states)
    history, checkpoints = before.advance(matrices, space.conflict_state)
    trip_history.save_sums(session, vehicle_pk, stored_sums(history))
    trip_history.add_checkpoints(session, vehicle_pk, stored_checkpoints(checkpoints))
    trip_history.drop_checkpoints_below(
        session, vehicle_pk, older_half_threshold(history.transitions)
    )


@dataclass(frozen=True, slots=True)
class RecordedTrips:
    """What the fit route has of a vehicle's recorded trips."""

    n_trips: int
    """The trips recorded."""
    halves: TripHalves | None
    """Their halves for the drift test, cut at the first checkpoint at or past the half
    point; None when no trip has a transition out of rows 1..D."""
    moments: tuple[PartMoments, ...] | None
    """Each part's between-trip moments (`PARTS` order); None without trips."""


def recorded_trips(session: Session, vehicle_pk: int, n_states: int) -> RecordedTrips:
    """The vehicle's trips cut into the drift test's halves, from its sums and one
    checkpoint, and their between-trip moments."""
    stored = trip_history.sums_and_older(session, vehicle_pk)
    if stored is None:
        return RecordedTrips(n_trips=0, halves=None, moments=None)
    moments = moments_from_json(stored.moments)
    if stored.older is None:
        return RecordedTrips(n_trips=stored.n_trips, halves=None, moments=moments)
    latest = Checkpoint(stored.n_trips, stored.transitions, unpack_counts(stored.counts, n_states))
    older = Checkpoint(
        stored.older.n_trips, stored.older.transitions, unpack_counts(stored.older.counts, n_states)
    )
    return RecordedTrips(n_trips=stored.n_trips, halves=halves_at(older, latest), moments=moments)
