"""Quotes: the fast path of POST /v1/quotes, and reading them back.

`create_quote` is the service's hot route: it reads its key, its Idempotency-Key and its body
by hand, because FastAPI's dependency and body machinery cost a quote more than pricing it
(docs/service.md, Concurrency and performance); it authenticates with `auth.tenant_of` (a
cached key costs no session) and hands the quote to the app's group commit of quotes
(`services.quote_commits`).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable
from typing import Annotated

from fastapi import APIRouter, Path, Request
from pydantic import TypeAdapter
from starlette.responses import Response

from app.api.auth import bearer_key, tenant_of
from app.api.bodies import idempotency_of, json_body, read_json
from app.api.deps import IdempotencyKey, TenantDep, checked
from app.api.problems import PROBLEMS
from app.api.unit_of_work import unit_of_work
from app.responses import Answer, answer_response
from app.schemas.quotes import QuoteOut, QuotePreview, QuoteRequest
from app.services import posteriors, quotes
from app.services.cpu_pool import CpuPool
from app.services.idempotency import Idempotency
from app.services.quote_commits import QuoteCommits

router = APIRouter(prefix="/v1/quotes", tags=["quotes"])


#: What the signature would declare: the key, the Idempotency-Key header and the body (read by
#: hand: see the module docstring).
CREATE_QUOTE_OPENAPI = {
    "parameters": [
        {
            "name": "dry_run",
            "in": "query",
            "required": False,
            "description": "Price and explain without storing anything: the answer is a 200 "
            "with the quote's figures and no quote_id (an Idempotency-Key is then ignored).",
            "schema": {"type": "boolean", "default": False, "title": "Dry Run"},
        },
        IdempotencyKey.openapi(),
    ],
    "requestBody": {
        "required": True,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/QuoteRequest"}}},
    },
    "security": [{"HTTPBearer": []}],
}


_BOOLEAN = TypeAdapter(bool)


def _dry_run(request: Request) -> bool:
    """The dry_run query parameter, read as FastAPI reads a bool."""
    value = request.query_params.get("dry_run")
    return False if value is None else checked(_BOOLEAN, value, ("query", "dry_run"))


@router.post(
    "",
    operation_id="create_quote",
    response_model=QuoteOut,
    status_code=201,
    responses={
        200: {"model": QuotePreview, "description": "A dry run: priced, nothing stored."},
        **PROBLEMS,
    },
    openapi_extra=CREATE_QUOTE_OPENAPI,
)
async def create_quote(request: Request) -> Response:
    """Price a vehicle from its latest profile and store the quote (or, as a dry run, not)."""
    # Before the body: without a known key the request is a 401 and none of its body is read.
    tenant = tenant_of(request, bearer_key(request))  # a key the cache knows costs no query
    dry_run = _dry_run(request)
    body, idempotency = await _quote_request(request, dry_run=dry_run)
    if dry_run:

        async def preview(on_the_loop: bool) -> Response:
            with unit_of_work(request) as session, _share(on_the_loop):
                return answer_response(Answer(200, quotes.price_quote(session, tenant, body), {}))

        return await _priced(preview)

    commits: QuoteCommits = request.app.state.quote_commits

    async def issue(on_the_loop: bool) -> Response:
        share = LOOP_SHARE_POINTS if on_the_loop else None
        return answer_response(await commits.issue(tenant, body, idempotency, loop_share=share))

    return await _priced(issue)


#: The posterior work a quote may do on the event loop (`posteriors.loop_share`), in rule
#: points: about 10 ms here. A quote of a few traffic items prices within it; one of many
#: items with a density model of p0, or on a posterior whose rule must be refined, is priced
#: in a thread first (docs/service.md, The event loop).
LOOP_SHARE_POINTS = 300_000
#: Times a quote's figures are computed in a thread before it is priced on the loop whatever
#: they cost (each time they changed under it: another profile, prior or calibration).
OFF_THE_LOOP_ROUNDS = 3


def _share(on_the_loop: bool) -> contextlib.AbstractContextManager[None]:
    return posteriors.loop_share(LOOP_SHARE_POINTS) if on_the_loop else contextlib.nullcontext()


async def _priced(answer: Callable[[bool], Awaitable[Response]]) -> Response:
    """`answer(on_the_loop)`, whose figures are computed in a thread first wherever they are
    over the loop's share (`quotes.QuoteOffTheLoop`); the loop then finds them."""
    for _ in range(OFF_THE_LOOP_ROUNDS):
        try:
            return await answer(True)
        except quotes.QuoteOffTheLoop as heavy:
            await asyncio.to_thread(heavy.price)
    return await answer(False)


async def _quote_request(request: Request, *, dry_run: bool) -> tuple[QuoteRequest, Idempotency]:
    """The quote's body and Idempotency (none for a dry run, which ignores the key). A body
    whose Content-Length says it is small, as a quote's is, is read and parsed at once; any
    other streams, and a large one is parsed in the CPU pool's process (`bodies.read_json`),
    so that no body a client can send holds the event loop."""
    content_type = request.headers.get("content-type")
    length = request.headers.get("content-length")
    pool: CpuPool = request.app.state.cpu_pool
    key = None if dry_run else IdempotencyKey.read(request)
    if length is None or not length.isdigit() or int(length) > pool.inline_bytes:
        return await read_json(request, QuoteRequest, key)
    raw = await request.body()
    return json_body(QuoteRequest, raw, content_type), idempotency_of(request, key, raw)


@router.get("/{quote_id}", operation_id="read_quote", response_model=QuoteOut, responses=PROBLEMS)
async def read_quote(
    quote_id: Annotated[str, Path(pattern=quotes.QUOTE_ID_PATTERN, description="The quote's id.")],
    request: Request,
    tenant: TenantDep,
) -> QuoteOut:
    """A stored quote, as issued."""
    with unit_of_work(request) as session:
        return quotes.read_quote(session, tenant, quote_id)
