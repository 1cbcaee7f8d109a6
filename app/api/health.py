"""Liveness and readiness."""

from __future__ import annotations

from fastapi import APIRouter, Request
from pydantic import BaseModel, Field
from sqlalchemy import text
from starlette.responses import Response

from app.errors import problem_response

router = APIRouter(tags=["health"])


class Health(BaseModel):
    """Health of the process."""

    status: str = Field(description="ok (alive) or ready (database reachable).")


@router.get("/healthz", operation_id="healthz", response_model=Health)
async def healthz() -> Health:
    """The process is up."""
    return Health(status="ok")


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
    return Health(status="ready")
