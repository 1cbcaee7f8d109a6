"""Posting data for a vehicle: one trip's telemetry, or aggregated state counts.

Both lock the vehicle row for the transaction, add to its counts and refit its profile, so
concurrent posts for one vehicle queue and lose nothing. A trip is recorded once per trip_id
and a count upload once per upload_id: a retry returns what the first post did.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session

from app.config import Settings
from app.db import repositories
from app.db.tables import CountUpload, Trip
from app.errors import (
    ConflictError,
    FieldIssue,
    InvalidInputError,
)
from app.schemas.trips import (
    StateCountsRequest,
    StateCountsResponse,
    TripFields,
    TripResponse,
)
from app.services import trip_history
from app.services.count_records import pack_counts
from app.services.field_errors import fields_under
from app.services.state_spaces import resolved, space_from_config, space_from_json, space_to_json
from app.services.stored_counts import counts_to_json
from app.services.tenants import TenantRef, default_space
from app.services.trip_summaries import recorded_summary, trip_summary_out
from app.services.vehicle_counts import MAX_TOTAL, add_counts, latest_profile, lock_vehicle
from models import (
    MAX_DENSITY_VEH_PER_KM,
    StateSpace,
    Telemetry,
    TransitionCounts,
    TripSummary,
    count_trip,
)

_PER_FRAME_DENSITY = "density_veh_per_km"


@dataclass(frozen=True)
class Posted:
    """A use case's answer and whether it created something (201) or replayed (200)."""

    body: TripResponse | StateCountsResponse
    created: bool


@dataclass(frozen=True)
class DecodedTrip:
    """A trip request: its fields, and its frames as float64 columns (null -> NaN; at least
    one frame), as `api.trip_bodies` decodes it."""

    fields: TripFields
    columns: dict[str, NDArray[np.float64]]


def _content_sha256(fields: TripFields, columns: dict[str, NDArray[np.float64]]) -> str:
    """A hash of what the trip says, independent of JSON formatting and of rows vs columns."""
    digest = hashlib.sha256()
    digest.update(
        repr((fields.density_veh_per_km, fields.flow_veh_per_h, fields.speed_km_per_h)).encode()
    )
    for name in sorted(columns):
        digest.update(name.encode())
        digest.update(np.where(np.isnan(columns[name]), np.nan, columns[name]).tobytes())
    return digest.hexdigest()


def _trip_density(request: TripFields, columns: dict[str, NDArray[np.float64]]) -> float | None:
    if request.density_veh_per_km is not None:
        return request.density_veh_per_km
    if request.flow_veh_per_h is None:
        return None
    speed = request.speed_km_per_h
    if speed is None:
        follower = columns.get("v_follow_mps")
        if follower is None or follower.size == 0:
            raise InvalidInputError(
                "speed_km_per_h: needed to turn flow into density without v_follow_mps",
                [FieldIssue("speed_km_per_h", "required with flow_veh_per_h and no speeds")],
            )
        speed = float(np.mean(follower)) * 3.6
        if not speed > 0.0:
            raise InvalidInputError(
                "speed_km_per_h: the trip's mean speed is 0, so flow gives no density",
                [FieldIssue("speed_km_per_h", "required when the trip's mean speed is 0")],
            )
    density = request.flow_veh_per_h / speed
    if density > MAX_DENSITY_VEH_PER_KM:
        raise InvalidInputError(
            f"flow_veh_per_h: flow / speed = {density:g} veh/km is not a traffic density",
            [FieldIssue("flow_veh_per_h", f"gives a density above {MAX_DENSITY_VEH_PER_KM:g}")],
        )
    return density


@dataclass(frozen=True)
class CountedTrip:
    """A trip body decoded and counted under a state space, before anything is stored."""

    fields: TripFields
    content_sha256: str
    #: The trip's own density (None: per-frame densities, or none given).
    density_veh_per_km: float | None
    trip: TripSummary


def trip_space(
    session: Session, tenant: TenantRef, vehicle_id: str, settings: Settings
) -> StateSpace:
    """The state space a trip of the vehicle is counted under: the vehicle's, or for a new
    vehicle the tenant's default."""
    stored = repositories.vehicle_state_space(session, tenant.id, vehicle_id)
    return space_from_json(stored) if stored is not None else default_space(tenant, settings)


def count_decoded(
    decoded: DecodedTrip, space: StateSpace, *, density_bin_veh_per_km: float
) -> CountedTrip:
    """Count a decoded trip under `space`, its densities binned to `density_bin_veh_per_km`
    (no database: it may run in the CPU pool's process)."""
    request, prefix = decoded.fields, "frames"
    columns = dict(decoded.columns)
    content = _content_sha256(request, columns)
    per_frame = columns.pop(_PER_FRAME_DENSITY, None)
    density = _trip_density(request, columns)
    if per_frame is not None and density is not None:
        raise InvalidInputError(
            "frames.density_veh_per_km: give a per-frame density or a trip density, not both",
            [FieldIssue("frames.density_veh_per_km", "conflicts with the trip's density")],
        )
    with fields_under(prefix):
        telemetry = Telemetry.from_columns(**columns)
        trip = count_trip(
            telemetry,
            space,
            density_veh_per_km=per_frame if per_frame is not None else density,
            density_bin_veh_per_km=density_bin_veh_per_km,
        )
    return CountedTrip(request, content, density, trip)


def post_trip(
    session: Session,
    tenant: TenantRef,
    vehicle_id: str,
    counted: CountedTrip,
    settings: Settings,
) -> Posted:
    """Add a counted trip to the vehicle's counts and refit its profile."""
    trip_id = counted.fields.trip_id
    vehicle = lock_vehicle(session, tenant.id, vehicle_id, default_space(tenant, settings))
    existing = repositories.get_trip(session, vehicle.id, trip_id)
    if existing is not None:
        if existing.content_sha256 != counted.content_sha256:
            raise ConflictError(
                f"trip {trip_id!r} of vehicle {vehicle_id!r} was recorded with other "
                "frames; post it under a new trip_id",
                [FieldIssue("trip_id", "already recorded with different content")],
            )
        summary = recorded_summary(existing, space_from_json(vehicle.state_space))
        return Posted(
            TripResponse(trip=summary, duplicate=True, profile=latest_profile(session, vehicle)),
            created=False,
        )
    space = space_from_json(vehicle.state_space)
    if space != counted.trip.counts.space:
        # Created under its own config by a state-counts post since the trip was counted.
        raise ConflictError(
            f"vehicle {vehicle_id!r} was given another state space while the trip was "
            "counted; post it again",
            [FieldIssue("frames", "counted under another state space than the vehicle's")],
        )
    summary = trip_summary_out(trip_id, counted.trip, counted.density_veh_per_km)
    matrix = counted.trip.counts.matrix[np.newaxis]
    (record,) = pack_counts(matrix)
    session.add(
        Trip(
            vehicle_pk=vehicle.id,
            trip_id=trip_id,
            content_sha256=counted.content_sha256,
            summary=summary.model_dump(mode="json", exclude={"transition_counts"}),
            counts=record,
        )
    )
    trip_history.record_trips(session, vehicle.id, space, matrix)
    profile = add_counts(session, vehicle, counted.trip.counts)
    return Posted(TripResponse(trip=summary, duplicate=False, profile=profile), created=True)


def _matrix_of(request: StateCountsRequest, space: StateSpace) -> NDArray[np.int64]:
    n = space.n_states
    if request.transition_counts is not None:
        rows = request.transition_counts
        if len(rows) != n or any(len(row) != n for row in rows):
            raise InvalidInputError(
                f"transition_counts: must be {n} x {n} for D = {space.n_intervals}",
                [FieldIssue("transition_counts", f"must be {n} x {n}")],
            )
        return np.array(rows, dtype=np.int64)
    assert request.transitions is not None
    # Summed in Python's exact integers and checked before anything is cast to int64 (a sum
    # there wraps past 2**63 with only a warning).
    totals: dict[tuple[int, int], int] = {}
    for index, item in enumerate(request.transitions):
        for name, state in (("from", item.from_state), ("to", item.to_state)):
            if state >= n:
                raise InvalidInputError(
                    f"transitions[{index}].{name} = {state}: states run 0..{n - 1}",
                    [FieldIssue(f"transitions[{index}].{name}", f"must be <= {n - 1}")],
                )
        cell = (item.from_state, item.to_state)
        total = totals.get(cell, 0) + item.count
        if total > MAX_TOTAL:
            raise InvalidInputError(
                f"transitions[{index}].count: the entries for {cell[0]} -> {cell[1]} sum to "
                f"{total} by this one, over a vehicle's largest total, 2**62",
                [FieldIssue(f"transitions[{index}].count", "the entries' sum must be <= 2**62")],
            )
        totals[cell] = total
    matrix = np.zeros((n, n), dtype=np.int64)
    for (row, column), total in totals.items():
        matrix[row, column] = total
    return matrix


@dataclass(frozen=True)
class CountedUpload:
    """A state-counts upload validated and summed, before anything is stored."""

    upload_id: str | None
    counts: TransitionCounts
    content_sha256: str


def count_state_counts(
    request: StateCountsRequest, *, max_intervals: int, density_bin_veh_per_km: float
) -> CountedUpload:
    """The counts of an upload under its own config (no database)."""
    space = space_from_config(request.config, max_intervals=max_intervals)
    matrix = _matrix_of(request, space)
    with fields_under(""):
        counts = TransitionCounts.from_matrix(
            space,
            matrix,
            n_trips=request.n_trips,
            density_veh_per_km=request.density_veh_per_km,
            density_bin_veh_per_km=density_bin_veh_per_km,
        )
    content = hashlib.sha256(
        repr(
            (space_to_json(space), matrix.tolist(), request.n_trips, request.density_veh_per_km)
        ).encode()
    ).hexdigest()
    return CountedUpload(request.upload_id, counts, content)


def post_state_counts(
    session: Session, tenant: TenantRef, vehicle_id: str, upload: CountedUpload
) -> Posted:
    """Add an upload's counts to a vehicle (created under their config) and refit its profile."""
    space = upload.counts.space
    vehicle = lock_vehicle(session, tenant.id, vehicle_id, space)
    stored_space = space_from_json(vehicle.state_space)
    if stored_space != space:
        raise ConflictError(
            f"vehicle {vehicle_id!r} has counts under another config "
            f"({space_to_json(stored_space)})",
            [FieldIssue("config", "differs from the config of the vehicle's counts")],
        )
    if upload.upload_id is not None:
        existing = repositories.get_count_upload(session, vehicle.id, upload.upload_id)
        if existing is not None:
            if existing.content_sha256 != upload.content_sha256:
                raise ConflictError(
                    f"upload {upload.upload_id!r} was recorded with other counts",
                    [FieldIssue("upload_id", "already recorded with different content")],
                )
            return Posted(
                StateCountsResponse(
                    duplicate=True, config=resolved(space), profile=latest_profile(session, vehicle)
                ),
                created=False,
            )
    session.add(
        CountUpload(
            vehicle_pk=vehicle.id,
            upload_id=upload.upload_id,
            content_sha256=upload.content_sha256,
            counts=counts_to_json(upload.counts),
        )
    )
    profile = add_counts(session, vehicle, upload.counts)
    return Posted(
        StateCountsResponse(duplicate=False, config=resolved(space), profile=profile), created=True
    )
