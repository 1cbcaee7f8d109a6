"""Quotes."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request
from sqlalchemy.orm import Session
from starlette.responses import Response

from app.api.deps import (
    IDEMPOTENCY_KEY_DESCRIPTION,
    IDEMPOTENCY_KEY_MAX_LENGTH,
    IDEMPOTENCY_KEY_PATTERN,
    ApiKeyDep,
    authenticated,
    bearer_key,
    idempotency_of,
    json_body,
    unit_of_work,
)
from app.api.problems import PROBLEMS
from app.db import repositories
from app.errors import ServiceError
from app.schemas.quotes import QuoteOut, QuoteRequest
from app.services import quotes
from app.services.group_commit import GroupCommit, Refused

router = APIRouter(prefix="/v1/quotes", tags=["quotes"])


#: What the signature would declare: the key, the Idempotency-Key header and the body. The
#: handler reads them itself, because FastAPI's dependency and body machinery cost a quote more
#: than pricing it (measured: a handler declaring them that does nothing answers at 56% of the
#: no-op rate; one reading them by hand at 95%).
CREATE_QUOTE_OPENAPI = {
    "parameters": [
        {
            "name": "Idempotency-Key",
            "in": "header",
            "required": False,
            "description": IDEMPOTENCY_KEY_DESCRIPTION,
            "schema": {
                "anyOf": [
                    {
                        "type": "string",
                        "maxLength": IDEMPOTENCY_KEY_MAX_LENGTH,
                        "pattern": IDEMPOTENCY_KEY_PATTERN,
                    },
                    {"type": "null"},
                ],
                "title": "Idempotency-Key",
                "description": IDEMPOTENCY_KEY_DESCRIPTION,
            },
        }
    ],
    "requestBody": {
        "required": True,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/QuoteRequest"}}},
    },
    "security": [{"HTTPBearer": []}],
}


@router.post(
    "",
    operation_id="create_quote",
    response_model=QuoteOut,
    status_code=201,
    responses=PROBLEMS,
    openapi_extra=CREATE_QUOTE_OPENAPI,
)
async def create_quote(request: Request) -> Response:
    """Price a vehicle from its latest profile and store the quote."""
    key = bearer_key(request)  # before the body: a request without a key is a 401
    idempotency = await idempotency_of(request)
    body = json_body(QuoteRequest, await request.body(), request.headers.get("content-type"))
    tenant = authenticated(request, key)

    def unit(session: Session) -> Response | Refused:
        def produce() -> tuple[int, QuoteOut, dict[str, str]]:
            quote = quotes.create_quote(session, tenant, body)
            return 201, quote, {"Location": f"/v1/quotes/{quote.quote_id}"}

        queued = repositories.queued_quotes(session)
        try:
            return idempotency.respond(session, tenant, produce)
        except ServiceError as exc:
            # A quote is queued, and its idempotency record added, only once it is priced:
            # an error before that (unknown vehicle, not priceable, a reused key) wrote
            # nothing, and its neighbours need not be rerun.
            if repositories.queued_quotes(session) == queued and not session.new:
                return Refused(exc)
            raise

    # Quotes that arrive together are stored in one transaction (services.group_commit), in
    # the order of their idempotency records' keys, the only rows a quote locks.
    commits: GroupCommit = request.app.state.quote_commits
    return await commits.submit(
        unit, needs=(tenant.id, body.vehicle_id), order=f"{tenant.id}:{idempotency.key or ''}"
    )


@router.get("/{quote_id}", operation_id="read_quote", response_model=QuoteOut, responses=PROBLEMS)
async def read_quote(
    quote_id: Annotated[str, Path(pattern=quotes.QUOTE_ID_PATTERN, description="The quote's id.")],
    request: Request,
    key: ApiKeyDep,
) -> QuoteOut:
    """A stored quote, as issued."""
    with unit_of_work(request, key) as (session, tenant):
        return quotes.read_quote(session, tenant, quote_id)
