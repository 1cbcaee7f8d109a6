"""A vehicle's data and profiles."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Concatenate, ParamSpec, TypeVar

from fastapi import APIRouter, Path, Request
from pydantic import BaseModel
from sqlalchemy.orm import Session
from starlette.responses import Response

from app.api.bodies import json_body, json_request_body, require_json, streamed_body
from app.api.deps import (
    IdempotencyKeyDep,
    PageDep,
    SettingsDep,
    TenantDep,
)
from app.api.problems import PROBLEMS
from app.api.trip_bodies import count_trip_body
from app.api.unit_of_work import read_in_a_thread, unit_of_work
from app.responses import answer_response, json_response, page_response
from app.schemas.common import (
    IDENTIFIER_MAX_LENGTH,
    IDENTIFIER_PATTERN,
    IDENTIFIER_RULE,
    STORED_IDENTIFIER_PATTERN,
    Page,
)
from app.schemas.fit import FitReport
from app.schemas.profiles import ProfileOut
from app.schemas.quotes import QuoteOut
from app.schemas.trips import StateCountsRequest, StateCountsResponse, TripResponse
from app.services import ingest, model_fit, profiles, quotes
from app.services.cpu_pool import CpuPool
from app.services.idempotency import Idempotency
from app.services.tenants import TenantRef

router = APIRouter(prefix="/v1/vehicles", tags=["vehicles"])

P = ParamSpec("P")
R = TypeVar("R")

VehicleId = Annotated[
    str,
    Path(
        min_length=1,
        max_length=IDENTIFIER_MAX_LENGTH,
        pattern=IDENTIFIER_PATTERN,
        description=f"The client's id of the vehicle (e.g. its VIN): {IDENTIFIER_RULE}.",
    ),
]
"""A vehicle that data are posted for (it may be new)."""
StoredVehicleId = Annotated[
    str,
    Path(
        min_length=1,
        max_length=IDENTIFIER_MAX_LENGTH,
        pattern=STORED_IDENTIFIER_PATTERN,
        description="The client's id of the vehicle (e.g. its VIN).",
    ),
]
"""A vehicle that is read: ids stored before the rule refused ids made only of dots are
still found."""


def _post(
    request: Request,
    tenant: TenantRef,
    idempotency: Idempotency,
    use_case: Callable[[Session], ingest.Posted],
) -> Response:
    """Run a data-posting use case, its body decoded already, in a unit of work: 201 when it
    added data, 200 on a replay."""
    with unit_of_work(request, write=True) as session:

        def produce() -> tuple[int, BaseModel, dict[str, str]]:
            posted = use_case(session)
            return (201 if posted.created else 200), posted.body, {}

        return answer_response(idempotency.respond(session, tenant, produce))


TRIP_BODY = json_request_body("TripRequest")
STATE_COUNTS_BODY = json_request_body("StateCountsRequest")


@router.post(
    "/{vehicle_id}/trips",
    operation_id="post_trip",
    response_model=TripResponse,
    status_code=201,
    responses={200: {"model": TripResponse, "description": "Trip already recorded."}, **PROBLEMS},
    openapi_extra=TRIP_BODY,
)
async def post_trip(
    vehicle_id: VehicleId,
    request: Request,
    tenant: TenantDep,
    settings: SettingsDep,
    idempotency_key: IdempotencyKeyDep = None,
) -> Response:
    """Count one trip's telemetry, add it to the vehicle's counts and refit its profile."""
    require_json(request.headers.get("content-type"))
    with unit_of_work(request) as session:
        space = ingest.trip_space(session, tenant, vehicle_id, settings)
    trip, idempotency = await _counted(
        request,
        idempotency_key,
        count_trip_body,
        space,
        max_frames=settings.max_frames_per_trip,
        density_bin_veh_per_km=settings.density_bin_veh_per_km,
    )
    return _post(
        request,
        tenant,
        idempotency,
        lambda session: ingest.post_trip(session, tenant, vehicle_id, trip, settings),
    )


@router.post(
    "/{vehicle_id}/state-counts",
    operation_id="post_state_counts",
    response_model=StateCountsResponse,
    status_code=201,
    responses={
        200: {"model": StateCountsResponse, "description": "Upload already recorded."},
        **PROBLEMS,
    },
    openapi_extra=STATE_COUNTS_BODY,
)
async def post_state_counts(
    vehicle_id: VehicleId,
    request: Request,
    tenant: TenantDep,
    settings: SettingsDep,
    idempotency_key: IdempotencyKeyDep = None,
) -> Response:
    """Add aggregated transition counts to the vehicle and refit its profile."""
    upload, idempotency = await _counted(
        request,
        idempotency_key,
        decode_state_counts,
        request.headers.get("content-type"),
        max_intervals=settings.max_intervals,
        density_bin_veh_per_km=settings.density_bin_veh_per_km,
    )
    return _post(
        request,
        tenant,
        idempotency,
        lambda session: ingest.post_state_counts(session, tenant, vehicle_id, upload),
    )


def decode_state_counts(
    body: bytes, content_type: str | None, *, max_intervals: int, density_bin_veh_per_km: float
) -> ingest.CountedUpload:
    """A state-counts body validated and summed (no database: it may run in the CPU pool's
    process)."""
    return ingest.count_state_counts(
        json_body(StateCountsRequest, body, content_type),
        max_intervals=max_intervals,
        density_bin_veh_per_km=density_bin_veh_per_km,
    )


async def _counted(
    request: Request,
    idempotency_key: str | None,
    count: Callable[Concatenate[bytes, P], R],
    *args: P.args,
    **kwargs: P.kwargs,
) -> tuple[R, Idempotency]:
    """`count(body, ...)` of the request's body, and the request's Idempotency: a large body
    is counted in the CPU pool's process, so that neither its bytes nor its parse hold the
    event loop (`bodies.streamed_body`)."""
    pool: CpuPool = request.app.state.cpu_pool
    async with streamed_body(request, idempotency_key) as (body, idempotency):
        return await pool.run(count, body, *args, **kwargs), idempotency


@router.get(
    "/{vehicle_id}/profile",
    operation_id="read_profile",
    response_model=ProfileOut,
    responses=PROBLEMS,
)
async def read_profile(
    vehicle_id: StoredVehicleId, request: Request, tenant: TenantDep
) -> Response:
    """The vehicle's latest risk profile."""
    return await read_in_a_thread(
        request,
        lambda session: json_response(profiles.read_latest_profile(session, tenant.id, vehicle_id)),
    )


@router.get(
    "/{vehicle_id}/profiles",
    operation_id="list_profiles",
    response_model=Page[ProfileOut],
    responses=PROBLEMS,
)
async def list_profiles(
    vehicle_id: StoredVehicleId, request: Request, tenant: TenantDep, page: PageDep
) -> Response:
    """The vehicle's profile history, newest first."""
    return await read_in_a_thread(
        request,
        lambda session: page_response(
            profiles.list_profiles(
                session, tenant.id, vehicle_id, limit=page.limit, cursor=page.cursor
            )
        ),
    )


@router.get(
    "/{vehicle_id}/fit",
    operation_id="read_fit",
    response_model=FitReport,
    responses=PROBLEMS,
)
async def read_fit(vehicle_id: StoredVehicleId, request: Request, tenant: TenantDep) -> Response:
    """How well the chain describes the vehicle: the latest profile's G-test with
    every row, both model families' fits, and behaviour drift between the older and newer
    halves of its trips (computed now, from the trips as recorded)."""

    def report(session: Session) -> Response:
        vehicle_pk, profile = profiles.latest_stored_profile(session, tenant.id, vehicle_id)
        return json_response(model_fit.fit_report(session, vehicle_pk, profile))

    return await read_in_a_thread(request, report)


@router.get(
    "/{vehicle_id}/quotes",
    operation_id="list_vehicle_quotes",
    response_model=Page[QuoteOut],
    responses=PROBLEMS,
)
async def list_vehicle_quotes(
    vehicle_id: StoredVehicleId, request: Request, tenant: TenantDep, page: PageDep
) -> Response:
    """The vehicle's quotes, newest first."""
    return await read_in_a_thread(
        request,
        lambda session: page_response(
            quotes.list_quotes(session, tenant, vehicle_id, limit=page.limit, cursor=page.cursor)
        ),
    )
