"""Calibrations to claims: fit one from JSON or CSV claim rows (decoded and fitted in the
worker's CPU process, `fit_claims`), list, read, activate (docs/model.md, section 11;
docs/service.md, Priors, calibrations and the quote's basis)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import orjson
from fastapi import APIRouter, Path, Query, Request
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel
from starlette.responses import Response

from app.api.bodies import json_body, json_request_body, media_type, require_json, streamed_body
from app.api.claims_csv import read_claim_rows, too_many_claim_rows
from app.api.deps import IdempotencyKeyDep, PageDep, SettingsDep, TenantDep
from app.api.problems import PROBLEMS
from app.api.unit_of_work import read_in_a_thread, unit_of_work
from app.responses import answer_response, page_response
from app.schemas.calibrations import CalibrationOut, CalibrationRequest
from app.schemas.common import Page
from app.schemas.quotes import CurrencyCode
from app.services import calibrations
from app.services.calibration_fit import FittedCalibration, fit_calibration
from app.services.cpu_pool import CpuPool, database_sessions
from app.services.tenants import TenantRef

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
    request: Request,
    tenant: TenantDep,
    settings: SettingsDep,
    idempotency_key: IdempotencyKeyDep = None,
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
    is_csv = _is_csv(request)
    if is_csv and currency is None:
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
    content_type = request.headers.get("content-type")
    if not is_csv:
        require_json(content_type)
    form = ClaimsForm(
        content_type=content_type,
        csv=is_csv,
        currency=currency,
        model="elastic" if model == "elastic" else "proportional",
        activate=activate,
    )
    # Decoded and fitted in the CPU pool's process whatever the body's size: a few thousand
    # rows' fit already costs more than the loop may give (and statsmodels stays out of the
    # worker).
    pool: CpuPool = request.app.state.cpu_pool
    async with streamed_body(request, idempotency_key) as (body, idempotency):
        fitted = await pool.run_in_process(
            fit_claims,
            body,
            form=form,
            database_url=settings.database_url,
            sqlite_busy_timeout_s=settings.sqlite_busy_timeout_s,
            tenant=tenant,
            max_rows=settings.max_claim_rows,
        )
    with unit_of_work(request, write=True) as session:

        def produce() -> tuple[int, BaseModel, dict[str, str]]:
            made = calibrations.store_calibration(session, tenant, fitted)
            return 201, made, {"Location": f"/v1/calibrations/{made.calibration_id}"}

        return answer_response(idempotency.respond(session, tenant, produce))


@dataclass(frozen=True, slots=True)
class ClaimsForm:
    """How a claims body is read: JSON (a `CalibrationRequest`), or CSV with the rest of the
    request in the query."""

    content_type: str | None
    csv: bool
    currency: str | None
    """CSV only (the route refuses a CSV without it)."""
    model: Literal["proportional", "elastic"]
    activate: bool


def fit_claims(
    body: bytes,
    *,
    form: ClaimsForm,
    database_url: str,
    sqlite_busy_timeout_s: float,
    tenant: TenantRef,
    max_rows: int,
) -> FittedCalibration:
    """Decode a claims body (`decode_claims`) and fit the tenant's calibration to it, reading
    the tenant's data in a read transaction of the calling process (the CPU pool's:
    `cpu_pool.database_sessions`)."""
    request = decode_claims(body, form, max_rows=max_rows)
    with database_sessions(database_url, sqlite_busy_timeout_s)() as session:
        return fit_calibration(session, tenant, request)


def decode_claims(body: bytes, form: ClaimsForm, *, max_rows: int) -> CalibrationRequest:
    """The calibration request of a claims body: a CSV's rows with the query's currency, model
    and activation, or a JSON `CalibrationRequest`. More than `max_rows` rows is a 422 naming
    `rows` before any row is validated."""
    if form.csv:
        assert form.currency is not None  # the route refuses a CSV without it
        return CalibrationRequest(
            currency=form.currency,
            rows=read_claim_rows(body, max_rows=max_rows),
            model=form.model,
            activate=form.activate,
        )
    try:
        document = orjson.loads(body)
    except orjson.JSONDecodeError:
        document = None  # not JSON: pydantic says so below, as for every JSON body
    rows = document.get("rows") if isinstance(document, dict) else None
    if isinstance(rows, list) and len(rows) > max_rows:
        raise too_many_claim_rows(max_rows, len(rows))
    del document, rows
    return json_body(CalibrationRequest, body, form.content_type)


@router.get(
    "", operation_id="list_calibrations", response_model=Page[CalibrationOut], responses=PROBLEMS
)
async def list_calibrations(request: Request, tenant: TenantDep, page: PageDep) -> Response:
    """The tenant's calibrations, newest first."""
    return await read_in_a_thread(
        request,
        lambda session: page_response(
            calibrations.list_calibrations(session, tenant, limit=page.limit, cursor=page.cursor)
        ),
    )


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
