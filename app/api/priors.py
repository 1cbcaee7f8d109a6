"""Fleet priors: fit or set one, list and read them, activate one or none
(docs/model.md, section 10; docs/service.md, Priors, calibrations and the quote's basis)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request
from pydantic import BaseModel
from starlette.responses import Response

from app.api.bodies import json_request_body, read_json
from app.api.deps import IdempotencyKeyDep, PageDep, SettingsDep, TenantDep
from app.api.problems import PROBLEMS
from app.api.unit_of_work import unit_of_work
from app.schemas.common import Page
from app.schemas.priors import PriorOut, PriorRequest
from app.services import priors

router = APIRouter(prefix="/v1/priors", tags=["priors"])

PriorId = Annotated[str, Path(pattern=priors.PRIOR_ID_PATTERN, description="The prior's id.")]

CREATE_PRIOR_BODY = json_request_body("PriorRequest")


@router.post(
    "",
    operation_id="create_prior",
    response_model=PriorOut,
    status_code=201,
    responses=PROBLEMS,
    openapi_extra=CREATE_PRIOR_BODY,
)
async def create_prior(
    request: Request,
    tenant: TenantDep,
    settings: SettingsDep,
    idempotency_key: IdempotencyKeyDep = None,
) -> Response:
    """Fit the tenant's prior from its vehicles, or set one by hand, as its next version."""
    parsed, idempotency = await read_json(request, PriorRequest, idempotency_key)
    with unit_of_work(request, write=True) as session:

        def produce() -> tuple[int, BaseModel, dict[str, str]]:
            prior = priors.create_prior(session, tenant, parsed, settings)
            return 201, prior, {"Location": f"/v1/priors/{prior.prior_id}"}

        return idempotency.respond(session, tenant, produce)


@router.get("", operation_id="list_priors", response_model=Page[PriorOut], responses=PROBLEMS)
async def list_priors(request: Request, tenant: TenantDep, page: PageDep) -> Page[PriorOut]:
    """The tenant's priors, newest first."""
    with unit_of_work(request) as session:
        return priors.list_priors(session, tenant, limit=page.limit, cursor=page.cursor)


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
