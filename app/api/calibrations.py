"""Calibrations to claims: fit one from JSON or CSV claim rows, list, read, activate
(docs/model.md, section 11; docs/service.md, Priors, calibrations and the quote's basis)."""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, Path, Query, Request
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel
from starlette.responses import Response

from app.api.bodies import json_body, json_request_body, media_type
from app.api.deps import BodyDep, IdempotencyDep, PageDep, TenantDep
from app.api.problems import PROBLEMS
from app.api.unit_of_work import unit_of_work
from app.lazy_imports import import_then_freeze
from app.schemas.calibrations import CalibrationOut, CalibrationRequest
from app.schemas.common import Page
from app.schemas.quotes import CurrencyCode
from app.services import calibrations
from app.services.claims_csv import read_claim_rows

router = APIRouter(prefix="/v1/calibrations", tags=["calibrations"])

CalibrationId = Annotated[
    str, Path(pattern=calibrations.CALIBRATION_ID_PATTERN, description="The calibration's id.")
]

CSV_COLUMNS = (
    "vehicle_id, period_start, period_end (ISO dates), exposure_trips or exposure_hours, "
    "claim_count and optionally claim_amounts (a JSON array in its field)"
)

CREATE_CALIBRATION_BODY = json_request_body(
    "CalibrationRequest",
    also={
        "text/csv": {
            "schema": {"type": "string"},
            "example": (
                "vehicle_id,period_start,period_end,exposure_trips,claim_count,claim_amounts\n"
                'VIN-1,2025-01-01,2025-12-31,1450,1,"[3810.5]"\n'
                "VIN-2,2025-01-01,2025-12-31,980,0,\n"
            ),
        }
    },
)


def _is_csv(request: Request) -> bool:
    return media_type(request.headers.get("content-type")) == "text/csv"


@router.post(
    "",
    operation_id="create_calibration",
    response_model=CalibrationOut,
    status_code=201,
    responses=PROBLEMS,
    openapi_extra=CREATE_CALIBRATION_BODY,
)
async def create_calibration(
    body: BodyDep,
    request: Request,
    tenant: TenantDep,
    idempotency: IdempotencyDep,
    currency: Annotated[
        CurrencyCode | None, Query(description=f"CSV only: the currency. Columns: {CSV_COLUMNS}.")
    ] = None,
    model: Annotated[
        str | None,
        Query(pattern="^(proportional|elastic)$", description="CSV only: the fit quotes use."),
    ] = None,
    activate: Annotated[bool, Query(description="CSV only: activate it at once.")] = False,
) -> Response:
    """Fit the tenant's frequency and severity to claims experience, as its next version."""
    if _is_csv(request):
        if currency is None:
            raise RequestValidationError(
                [
                    {
                        "type": "missing",
                        "loc": ("query", "currency"),
                        "msg": "a CSV upload gives its currency as ?currency=",
                        "input": None,
                    }
                ]
            )
        parsed = CalibrationRequest(
            currency=currency,
            rows=read_claim_rows(body),
            model="elastic" if model == "elastic" else "proportional",
            activate=activate,
        )
    else:
        parsed = json_body(CalibrationRequest, body, request.headers.get("content-type"))
    # A process's first calibration imports statsmodels here: in a thread, so that neither the
    # loop nor a transaction (SQLite's write lock) waits for it.
    await asyncio.to_thread(import_then_freeze, calibrations.GLM_MODULE)
    with unit_of_work(request, write=True) as session:

        def produce() -> tuple[int, BaseModel, dict[str, str]]:
            made = calibrations.create_calibration(session, tenant, parsed)
            return 201, made, {"Location": f"/v1/calibrations/{made.calibration_id}"}

        return idempotency.respond(session, tenant, produce)


@router.get(
    "", operation_id="list_calibrations", response_model=Page[CalibrationOut], responses=PROBLEMS
)
async def list_calibrations(
    request: Request, tenant: TenantDep, page: PageDep
) -> Page[CalibrationOut]:
    """The tenant's calibrations, newest first."""
    with unit_of_work(request) as session:
        return calibrations.list_calibrations(session, tenant, limit=page.limit, cursor=page.cursor)


@router.get(
    "/{calibration_id}",
    operation_id="read_calibration",
    response_model=CalibrationOut,
    responses=PROBLEMS,
)
async def read_calibration(
    calibration_id: CalibrationId, request: Request, tenant: TenantDep
) -> CalibrationOut:
    """A stored calibration (stale when the prior has changed since)."""
    with unit_of_work(request) as session:
        return calibrations.read_calibration(session, tenant, calibration_id)


@router.post(
    "/{calibration_id}/activate",
    operation_id="activate_calibration",
    response_model=CalibrationOut,
    responses=PROBLEMS,
)
async def activate_calibration(
    calibration_id: CalibrationId, request: Request, tenant: TenantDep
) -> CalibrationOut:
    """Make the calibration the one quotes use (the one active before is no longer)."""
    with unit_of_work(request, write=True) as session:
        return calibrations.activate_calibration(session, tenant, calibration_id)
