"""The stateless model endpoint."""

from __future__ import annotations

from fastapi import APIRouter, Request
from starlette.responses import Response

from app.api.bodies import read_json
from app.api.deps import SettingsDep, TenantDep
from app.api.problems import PROBLEMS
from app.schemas.solve import SolveRequest, SolveResponse
from app.services.cpu_pool import CpuPool
from app.services.solve import INLINE_INTERVALS, solved_json
from app.services.state_spaces import space_from_config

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
    parsed = (await read_json(request, SolveRequest))[0]
    limit = settings.max_solve_intervals
    space = space_from_config(parsed.config, max_intervals=limit)  # D refused here if too large
    if space.n_intervals <= INLINE_INTERVALS:
        answer = solved_json(parsed, max_intervals=limit)
    else:
        pool: CpuPool = request.app.state.cpu_pool
        answer = await pool.call(solved_json, parsed, max_intervals=limit)
    return Response(answer, media_type="application/json")
