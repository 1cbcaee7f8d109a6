"""Posting data for a vehicle: one trip's telemetry, or aggregated state counts.

Both lock the vehicle row for the transaction, add to its counts and refit its profile, so
concurrent posts for one vehicle queue and lose nothing. A trip is recorded once per trip_id
and a count upload once per upload_id: a retry returns what the first post did.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson
from fastapi.exceptions import RequestValidationError
from numpy.typing import NDArray
from pydantic import ValidationError
from sqlalchemy.orm import Session

from app.config import Settings
from app.db import repositories
from app.db.base import utc_now
from app.db.tables import CountUpload, Trip, Vehicle
from app.errors import (
    ConflictError,
    FieldIssue,
    InvalidInputError,
    LimitExceededError,
    unreadable_body,
)
from app.schemas.common import finite_or_none
from app.schemas.profiles import ProfileOut
from app.schemas.trips import (
    ColumnarFrames,
    FrameRow,
    StateCountsRequest,
    StateCountsResponse,
    TripFields,
    TripResponse,
    TripSummaryOut,
)
from app.services import profiles, trip_history
from app.services.count_records import pack_counts, unpack_counts
from app.services.field_errors import fields_under
from app.services.state_spaces import resolved, space_from_config, space_from_json, space_to_json
from app.services.stored_counts import counts_from_json, counts_to_json
from app.services.tenants import TenantRef, default_space
from models import (
    MAX_DENSITY_VEH_PER_KM,
    StateSpace,
    Telemetry,
    TransitionCounts,
    TripSummary,
    count_trip,
)

COLUMNS = tuple(ColumnarFrames.model_fields)

#: A vehicle's summed counts stay below this (int64 holds 2**63 - 1).
_MAX_TOTAL = 2**62
_PER_FRAME_DENSITY = "density_veh_per_km"


@dataclass(frozen=True)
class Posted:
    """A use case's answer and whether it created something (201) or replayed (200)."""

    body: TripResponse | StateCountsResponse
    created: bool


#: Columns that may hold null (no leader, not approaching, unknown density).
NULLABLE = frozenset(COLUMNS) - {"t_s", "x_follow_m", "v_follow_mps"}
_NUMBER_TYPES = frozenset({float, int})
_NUMBER_OR_NULL_TYPES = frozenset({float, int, type(None)})


@dataclass(frozen=True)
class DecodedTrip:
    """A trip request: its fields, and its frames as float64 columns (null -> NaN)."""

    fields: TripFields
    columns: dict[str, NDArray[np.float64]]


def decode_trip(body: bytes, *, max_frames: int) -> DecodedTrip:
    """Parse and validate a trip body (the TripRequest schema) with orjson and numpy.

    Columnar frames skip per-element pydantic validation, which took longer than the rest of
    the request: each column is type-checked in one pass and converted to float64 in another.
    Row frames are validated row by row. The number of frames is checked against `max_frames`
    first, before any frame is validated.
    """
    try:
        document = orjson.loads(body)
    except orjson.JSONDecodeError as exc:
        raise unreadable_body(f"Invalid JSON: {exc}") from exc
    if not isinstance(document, dict):
        raise RequestValidationError(
            [{"type": "dict_type", "loc": ("body",), "msg": "Input should be an object"}]
        )
    if "frames" not in document:
        raise InvalidInputError("frames: required", [FieldIssue("frames", "required")])
    frames = document.pop("frames")
    _require_frames_within(frames, max_frames)
    try:
        fields = TripFields.model_validate(document)
    except ValidationError as exc:
        raise RequestValidationError(exc.errors(include_url=False)) from exc
    if isinstance(frames, dict):
        return DecodedTrip(fields, _decode_columns(frames))
    if isinstance(frames, list):
        return DecodedTrip(fields, _decode_rows(frames))
    raise InvalidInputError(
        "frames: must be an object of columns or a list of rows",
        [FieldIssue("frames", "must be an object of columns or a list of rows")],
    )


def _require_frames_within(frames: object, max_frames: int) -> None:
    """A trip of more than `max_frames` frames (by its rows, or its longest column) is refused
    before any of them is validated."""
    if isinstance(frames, list):
        n_frames = len(frames)
    elif isinstance(frames, dict):
        n_frames = max((len(v) for v in frames.values() if isinstance(v, list)), default=0)
    else:
        return
    if n_frames > max_frames:
        raise LimitExceededError(
            "frames",
            max_frames,
            f"frames: the trip has {n_frames} frames; the service takes at most {max_frames}",
        )


def _decode_columns(frames: dict[str, Any]) -> dict[str, NDArray[np.float64]]:
    columns = {}
    for name, values in frames.items():
        field = f"frames.{name}"
        if name not in COLUMNS:
            raise InvalidInputError(
                f"{field}: unknown column", [FieldIssue(field, f"unknown column; known: {COLUMNS}")]
            )
        if values is None:
            continue
        if not isinstance(values, list):
            raise InvalidInputError(
                f"{field}: must be a list", [FieldIssue(field, "must be a list")]
            )
        allowed = _NUMBER_OR_NULL_TYPES if name in NULLABLE else _NUMBER_TYPES
        if not set(map(type, values)) <= allowed:
            index = next(i for i, v in enumerate(values) if type(v) not in allowed)
            what = "a number or null" if name in NULLABLE else "a number"
            raise InvalidInputError(
                f"{field}[{index}]: must be {what}", [FieldIssue(field, f"must be {what}", index)]
            )
        columns[name] = np.array(values, dtype=np.float64)
    if "t_s" not in columns:
        raise InvalidInputError("frames.t_s: required", [FieldIssue("frames.t_s", "required")])
    return columns


def _decode_rows(rows: list[Any]) -> dict[str, NDArray[np.float64]]:
    parsed = []
    for index, row in enumerate(rows):
        try:
            parsed.append(FrameRow.model_validate(row))
        except ValidationError as exc:
            error = exc.errors(include_url=False)[0]
            field = ".".join(str(p) for p in error["loc"])
            raise InvalidInputError(
                f"frames[{index}].{field}: {error['msg']}",
                [FieldIssue(f"frames[{index}].{field}", error["msg"])],
            ) from exc
    present = set().union(*(row.model_fields_set for row in parsed)) if parsed else {"t_s"}
    return {
        name: np.array([getattr(row, name) for row in parsed], dtype=np.float64)
        for name in COLUMNS
        if name in present
    }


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


def count_trip_body(
    body: bytes, space: StateSpace, *, max_frames: int, density_bin_veh_per_km: float
) -> CountedTrip:
    """Decode a trip body and count it under `space`, its densities binned to
    `density_bin_veh_per_km`. It touches no database, so that a large trip can be counted in
    another process (`services.cpu_pool`)."""
    decoded = decode_trip(body, max_frames=max_frames)
    request, prefix = decoded.fields, "frames"
    columns = dict(decoded.columns)
    if columns["t_s"].size == 0:
        raise InvalidInputError(
            f"{prefix}.t_s: a trip needs at least one frame",
            [FieldIssue(f"{prefix}.t_s", f"needs 1 to {max_frames} frames")],
        )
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
            TripResponse(trip=summary, duplicate=True, profile=_latest(session, vehicle)),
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
        if total > _MAX_TOTAL:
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
                    duplicate=True, config=resolved(space), profile=_latest(session, vehicle)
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
    if largest > _MAX_TOTAL or stored.n_frames + counts.n_frames > _MAX_TOTAL:
        raise InvalidInputError(
            "transition_counts: the vehicle's totals would exceed 2**62",
            [FieldIssue("transition_counts", "the vehicle's totals would overflow")],
        )
    total = stored + counts
    vehicle.counts = counts_to_json(total)
    vehicle.updated_at = utc_now()
    return profiles.refit(session, vehicle)


def _latest(session: Session, vehicle: Vehicle) -> ProfileOut:
    row = repositories.get_profile(session, vehicle.id, vehicle.profile_version)
    assert row is not None
    return ProfileOut.model_validate(row.body)
