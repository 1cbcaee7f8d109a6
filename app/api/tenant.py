"""The calling tenant: read it, and choose its model family (docs/service.md,
Goodness of fit, drift and the model family)."""

from __future__ import annotations

from fastapi import APIRouter, Request

from app.api.bodies import json_request_body, read_json
from app.api.deps import SettingsDep, TenantDep
from app.api.problems import PROBLEMS
from app.api.unit_of_work import unit_of_work
from app.schemas.tenants import TenantOut, TenantPatch
from app.services import tenants

router = APIRouter(prefix="/v1/tenant", tags=["tenant"])


@router.get("", operation_id="read_tenant", response_model=TenantOut, responses=PROBLEMS)
async def read_tenant(request: Request, tenant: TenantDep, settings: SettingsDep) -> TenantOut:
    """The tenant whose key made the request: its name, model family and state space."""
    with unit_of_work(request) as session:
        return tenants.read_tenant(session, tenant, settings)


@router.patch(
    "",
    operation_id="update_tenant",
    response_model=TenantOut,
    responses=PROBLEMS,
    openapi_extra=json_request_body("TenantPatch"),
)
async def update_tenant(request: Request, tenant: TenantDep, settings: SettingsDep) -> TenantOut:
    """Choose the model family the tenant's quotes use from now on. Setting the family it has
    already changes nothing, so a retry is safe."""
    patch, _ = await read_json(request, TenantPatch)
    with unit_of_work(request, write=True) as session:
        return tenants.set_model_family(session, tenant, patch, settings)
