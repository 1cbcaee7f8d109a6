"""Quotes."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path
from starlette.responses import Response

from app.api.deps import IdempotencyDep, SessionDep, TenantDep
from app.api.problems import PROBLEMS
from app.schemas.quotes import QuoteOut, QuoteRequest
from app.services import quotes

router = APIRouter(prefix="/v1/quotes", tags=["quotes"])


@router.post(
    "", operation_id="create_quote", response_model=QuoteOut, status_code=201, responses=PROBLEMS
)
def create_quote(
    request: QuoteRequest, tenant: TenantDep, session: SessionDep, idempotency: IdempotencyDep
) -> Response:
    """Price a vehicle from its latest profile and store the quote."""

    def produce() -> tuple[int, QuoteOut, dict[str, str]]:
        quote = quotes.create_quote(session, tenant, request)
        return 201, quote, {"Location": f"/v1/quotes/{quote.quote_id}"}

    return idempotency.respond(session, tenant, produce)


@router.get("/{quote_id}", operation_id="read_quote", response_model=QuoteOut, responses=PROBLEMS)
def read_quote(
    quote_id: Annotated[str, Path(max_length=40, description="The quote's id.")],
    tenant: TenantDep,
    session: SessionDep,
) -> QuoteOut:
    """A stored quote, as issued."""
    return quotes.read_quote(session, tenant, quote_id)
