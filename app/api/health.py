"""Liveness and readiness."""

from __future__ import annotations

from fastapi import APIRouter, Request
from pydantic import BaseModel, Field
from sqlalchemy import text
from starlette.responses import Response

from app.errors import problem_response
from app.version import SERVICE_VERSION
from models import MODEL_VERSION

router = APIRouter(tags=["health"])


class Health(BaseModel):
    """Health of the process."""

    status: str = Field(description="ok (alive) or ready (database reachable).")
    version: str = Field(description="The service's release (the installed package's).")
    model_version: str = Field(
        description="The version of the mathematics, as profiles and quotes record it."
    )


#: What /healthz answers, made once.
_OK = Health(status="ok", version=SERVICE_VERSION, model_version=MODEL_VERSION)


@router.get("/healthz", operation_id="healthz", response_model=Health)
async def healthz() -> Health:
    """The process is up."""
    return _OK


@router.get(
    "/readyz",
    operation_id="readyz",
    response_model=Health,
    responses={503: {"description": "The database is not reachable."}},
)
async def readyz(request: Request) -> Health | Response:
    """The service can reach its database."""
    try:
        with request.app.state.engine.connect() as connection:
            connection.execute(text("SELECT 1"))
    except Exception as exc:
        return problem_response(
            request, 503, "not-ready", "Not ready", f"database unreachable: {type(exc).__name__}"
        )
    return _OK.model_copy(update={"status": "ready"})


class LoopLag(BaseModel):
    """The worker's worst event-loop lateness since the last read, and the worst net of the
    time its thread waited for a core (`app.loop_lag`)."""

    worst_lag_ms: float
    worst_held_ms: float


#: Mounted only where `RISKPRICING_EXPOSE_LOOP_LAG` is set (tests); not in the OpenAPI document.
loop_lag_router = APIRouter()


@loop_lag_router.get("/_test/loop-lag", include_in_schema=False)
async def read_loop_lag(request: Request) -> LoopLag:
    """The worst lateness since the last read, and start again."""
    worst = request.app.state.loop_lag.take_worst()
    return LoopLag(worst_lag_ms=worst.late_s * 1000.0, worst_held_ms=worst.held_s * 1000.0)
