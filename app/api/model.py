"""The stateless model endpoint."""

from __future__ import annotations

from fastapi import APIRouter, Request
from starlette.responses import Response

from app.api.deps import ApiKeyDep, SettingsDep, json_response, unit_of_work
from app.api.problems import PROBLEMS
from app.schemas.solve import SolveRequest, SolveResponse
from app.services.solve import solve

router = APIRouter(prefix="/v1/model", tags=["model"])


@router.post("/solve", operation_id="solve_model", response_model=SolveResponse, responses=PROBLEMS)
async def solve_model(
    body: SolveRequest, request: Request, key: ApiKeyDep, settings: SettingsDep
) -> Response:
    """Solve the chain of eq. 11 for given parameters: h, g, trip length and risk entropy."""
    with unit_of_work(request, key):
        return json_response(solve(body, max_intervals=settings.max_intervals))
