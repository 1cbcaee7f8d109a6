"""The tenant's book at a glance (docs/service.md, The portfolio)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from starlette.responses import Response

from app.api.deps import TenantDep
from app.api.problems import PROBLEMS
from app.api.unit_of_work import read_in_a_thread
from app.responses import json_response
from app.schemas.portfolio import PortfolioOut
from app.services import portfolio

router = APIRouter(prefix="/v1/portfolio", tags=["portfolio"])


@router.get("", operation_id="read_portfolio", response_model=PortfolioOut, responses=PROBLEMS)
async def read_portfolio(request: Request, tenant: TenantDep) -> Response:
    """The tenant's vehicles, the frequencies their latest stored quotes state and the basis
    they were priced on, and the active prior's and calibration's balance. Computed by the
    database, in a thread: its work grows with the book."""
    return await read_in_a_thread(
        request, lambda session: json_response(portfolio.read_portfolio(session, tenant))
    )
