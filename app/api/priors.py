"""Fleet priors: fit or set one, list and read them, activate one or none
(docs/model.md, section 10; docs/service.md, Priors, calibrations and the quote's basis)."""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, Path, Request
from pydantic import BaseModel
from starlette.responses import Response

from app.api.bodies import json_request_body, read_json
from app.api.deps import IdempotencyKeyDep, PageDep, SettingsDep, TenantDep
from app.api.problems import PROBLEMS
from app.api.unit_of_work import read_in_a_thread, unit_of_work
from app.responses import answer_response, page_response
from app.schemas.common import Page
from app.schemas.priors import PriorJobOut, PriorOut, PriorRequest
from app.services import prior_jobs, priors
from app.services.cpu_pool import CpuPool
from app.services.idempotency import Idempotency
from app.services.tenants import TenantRef

router = APIRouter(prefix="/v1/priors", tags=["priors"])

PriorId = Annotated[str, Path(pattern=priors.PRIOR_ID_PATTERN, description="The prior's id.")]

CREATE_PRIOR_BODY = json_request_body("PriorRequest")


@router.post(
    "",
    operation_id="create_prior",
    response_model=PriorOut,
    status_code=201,
    responses={
        202: {
            "model": PriorJobOut,
            "description": "A fleet prior of a tenant with more vehicles than a request fits "
            "(the service's prior_sync_max_vehicles): queued as a job; poll its Location.",
        },
        **PROBLEMS,
    },
    openapi_extra=CREATE_PRIOR_BODY,
)
async def create_prior(
    request: Request,
    tenant: TenantDep,
    settings: SettingsDep,
    idempotency_key: IdempotencyKeyDep = None,
) -> Response:
    """Fit the tenant's prior from its vehicles, or set one by hand, as its next version. A
    fleet of more vehicles than the service fits during a request is a job (202)."""
    parsed, idempotency = await read_json(request, PriorRequest, idempotency_key)
    fitted = None
    if parsed.source == "fleet":

        def read_fleet() -> tuple[int, list[tuple[str, str, str | None]] | None]:
            with unit_of_work(request) as session:
                return priors.fleet_for_request(session, tenant, settings)

        # Read in a thread, row by row (the loop is not held for the fleet's size), then
        # decoded and fitted in the worker's CPU process.
        vehicles, rows = await asyncio.to_thread(read_fleet)
        if rows is None:
            return _queue_job(request, tenant, parsed, vehicles, idempotency)
        pool: CpuPool = request.app.state.cpu_pool
        space = priors.fleet_space(tenant, settings)
        fitted = await pool.call(priors.fit_fleet, rows, space, parsed.min_vehicles)
    with unit_of_work(request, write=True) as session:

        def produce() -> tuple[int, BaseModel, dict[str, str]]:
            prior = priors.create_prior(session, tenant, parsed, settings, fitted)
            return 201, prior, {"Location": f"/v1/priors/{prior.prior_id}"}

        return answer_response(idempotency.respond(session, tenant, produce))


def _queue_job(
    request: Request,
    tenant: TenantRef,
    parsed: PriorRequest,
    vehicles: int,
    idempotency: Idempotency,
) -> Response:
    """Queue the fleet prior as a job of the batch queue: a 202 whose Location is the job."""
    with unit_of_work(request, write=True) as session:

        def produce() -> tuple[int, BaseModel, dict[str, str]]:
            job = prior_jobs.queue_job(session, tenant, parsed, vehicles)
            return 202, job, {"Location": f"/v1/priors/jobs/{job.job_id}"}

        response = answer_response(idempotency.respond(session, tenant, produce))
    request.app.state.batch_queued.set()  # this process's worker takes it up at once
    return response


@router.get(
    "/jobs/{job_id}", operation_id="read_prior_job", response_model=PriorJobOut, responses=PROBLEMS
)
async def read_prior_job(
    job_id: Annotated[
        str, Path(pattern=prior_jobs.PRIOR_JOB_ID_PATTERN, description="The job's id.")
    ],
    request: Request,
    tenant: TenantDep,
) -> PriorJobOut:
    """A fleet prior being fitted as a job: its status, and the prior it made once done."""
    with unit_of_work(request) as session:
        return prior_jobs.read_job(session, tenant, job_id)


@router.get("", operation_id="list_priors", response_model=Page[PriorOut], responses=PROBLEMS)
async def list_priors(request: Request, tenant: TenantDep, page: PageDep) -> Response:
    """The tenant's priors, newest first."""
    return await read_in_a_thread(
        request,
        lambda session: page_response(
            priors.list_priors(session, tenant, limit=page.limit, cursor=page.cursor)
        ),
    )


@router.get(
    "/active", operation_id="read_active_prior", response_model=PriorOut, responses=PROBLEMS
)
async def read_active_prior(request: Request, tenant: TenantDep) -> PriorOut:
    """The prior quotes use now (404 when they use the MLE)."""
    with unit_of_work(request) as session:
        return priors.read_active_prior(session, tenant)


@router.post(
    "/active/deactivate",
    operation_id="deactivate_prior",
    status_code=204,
    responses=PROBLEMS,
)
async def deactivate_prior(request: Request, tenant: TenantDep) -> Response:
    """No prior is active any more: quotes go back to the MLE."""
    with unit_of_work(request, write=True) as session:
        priors.deactivate_prior(session, tenant)
    return Response(status_code=204)


@router.get("/{prior_id}", operation_id="read_prior", response_model=PriorOut, responses=PROBLEMS)
async def read_prior(prior_id: PriorId, request: Request, tenant: TenantDep) -> PriorOut:
    """A stored prior."""
    with unit_of_work(request) as session:
        return priors.read_prior(session, tenant, prior_id)


@router.post(
    "/{prior_id}/activate",
    operation_id="activate_prior",
    response_model=PriorOut,
    responses=PROBLEMS,
)
async def activate_prior(prior_id: PriorId, request: Request, tenant: TenantDep) -> PriorOut:
    """Make the prior the one quotes use (the one active before is no longer)."""
    with unit_of_work(request, write=True) as session:
        return priors.activate_prior(session, tenant, prior_id)
