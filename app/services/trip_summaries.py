"""A counted trip's summary: as it is stored, and as the API shows it."""

from __future__ import annotations

from typing import Any

from app.db.tables import Trip
from app.schemas.common import finite_or_none
from app.schemas.trips import TripSummaryOut
from app.services.count_records import unpack_counts
from models import StateSpace, TripSummary


def trip_summary_out(trip_id: str, trip: TripSummary, density: float | None) -> TripSummaryOut:
    """A counted trip as the API shows it."""
    stored = trip_summary_json(trip_id, trip, density)
    return TripSummaryOut.model_validate(
        {**stored, "transition_counts": trip.counts.matrix.tolist()}
    )


def recorded_summary(trip: Trip, space: StateSpace) -> TripSummaryOut:
    """A recorded trip as the API shows it (what its first post answered): its stored
    summary with the counts of its record."""
    counts = unpack_counts(trip.counts, space.n_states)
    return TripSummaryOut.model_validate({**trip.summary, "transition_counts": counts.tolist()})


def trip_summary_json(trip_id: str, trip: TripSummary, density: float | None) -> dict[str, Any]:
    """A counted trip as it is stored: `TripSummaryOut` in its JSON form but for its counts,
    which are stored as a compact record (`Trip.counts`)."""
    return {
        "trip_id": trip_id,
        "n_frames": trip.n_frames,
        "n_segments": trip.n_segments,
        "n_transitions": trip.counts.n_transitions,
        "n_crashes": trip.n_crashes,
        "truncated": trip.truncated,
        "n_truncated_segments": trip.n_truncated_segments,
        "n_skipped_frames": trip.n_skipped_frames,
        "min_ttc_s": finite_or_none(trip.min_ttc_s),
        "state_frames": trip.state_frames.tolist(),
        "density_veh_per_km": density,
    }
