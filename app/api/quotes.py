"""Quotes."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request
from sqlalchemy.orm import Session
from starlette.responses import Response

from app.api.deps import ApiKeyDep, IdempotencyDep, authenticated, unit_of_work
from app.api.problems import PROBLEMS
from app.schemas.quotes import QuoteOut, QuoteRequest
from app.services import quotes
from app.services.group_commit import GroupCommit

router = APIRouter(prefix="/v1/quotes", tags=["quotes"])


@router.post(
    "", operation_id="create_quote", response_model=QuoteOut, status_code=201, responses=PROBLEMS
)
async def create_quote(
    body: QuoteRequest, request: Request, key: ApiKeyDep, idempotency: IdempotencyDep
) -> Response:
    """Price a vehicle from its latest profile and store the quote."""
    tenant = authenticated(request, key)

    def unit(session: Session) -> Response:
        def produce() -> tuple[int, QuoteOut, dict[str, str]]:
            quote = quotes.create_quote(session, tenant, body)
            return 201, quote, {"Location": f"/v1/quotes/{quote.quote_id}"}

        return idempotency.respond(session, tenant, produce)

    # Quotes that arrive together are stored in one transaction (services.group_commit).
    commits: GroupCommit = request.app.state.quote_commits
    return await commits.submit(unit)


@router.get("/{quote_id}", operation_id="read_quote", response_model=QuoteOut, responses=PROBLEMS)
async def read_quote(
    quote_id: Annotated[str, Path(max_length=40, description="The quote's id.")],
    request: Request,
    key: ApiKeyDep,
) -> QuoteOut:
    """A stored quote, as issued."""
    with unit_of_work(request, key) as (session, tenant):
        return quotes.read_quote(session, tenant, quote_id)
