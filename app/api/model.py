"""The stateless model endpoint."""

from __future__ import annotations

from fastapi import APIRouter, Request
from starlette.responses import Response

from app.api.bodies import read_json
from app.api.deps import SettingsDep, TenantDep
from app.api.problems import PROBLEMS
from app.responses import json_response
from app.schemas.solve import SolveRequest, SolveResponse
from app.services.solve import solve

router = APIRouter(prefix="/v1/model", tags=["model"])


#: The body is read by hand (`json_body`), after the key, as on every JSON route; documented
#: here as FastAPI would for a declared one.
SOLVE_BODY = {
    "requestBody": {
        "required": True,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/SolveRequest"}}},
    }
}


@router.post(
    "/solve",
    operation_id="solve_model",
    response_model=SolveResponse,
    responses=PROBLEMS,
    openapi_extra=SOLVE_BODY,
)
async def solve_model(request: Request, _: TenantDep, settings: SettingsDep) -> Response:
    """Solve the chain of eq. 11 for given parameters: h, g, trip length and risk entropy."""
    parsed, _ = await read_json(request, SolveRequest)
    return json_response(solve(parsed, max_intervals=settings.max_solve_intervals))
