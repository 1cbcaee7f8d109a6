"""The stateless model endpoint."""

from __future__ import annotations

from fastapi import APIRouter

from app.api.deps import SettingsDep, TenantDep
from app.api.problems import PROBLEMS
from app.schemas.solve import SolveRequest, SolveResponse
from app.services.solve import solve

router = APIRouter(prefix="/v1/model", tags=["model"])


@router.post("/solve", operation_id="solve_model", response_model=SolveResponse, responses=PROBLEMS)
def solve_model(request: SolveRequest, _tenant: TenantDep, settings: SettingsDep) -> SolveResponse:
    """Solve the chain of eq. 11 for given parameters: h, g, trip length and risk entropy."""
    return solve(request, max_intervals=settings.max_intervals)
