"""Quotes: the fast path of POST /v1/quotes, and reading them back.

`create_quote` is the service's hot route, so all of it is here: it reads its key, its
Idempotency-Key and its body by hand (FastAPI's dependency and body machinery cost a quote
more than pricing it), authenticates with `auth.tenant_of` (a cached key costs no session) and
hands the quote to the app's group commit (`services.group_commit`).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
from collections.abc import Awaitable, Callable
from typing import Annotated, TypeVar

from fastapi import APIRouter, Path, Request
from fastapi.exceptions import RequestValidationError
from pydantic import StringConstraints, TypeAdapter, ValidationError
from sqlalchemy.orm import Session
from starlette.responses import Response

from app.api.auth import bearer_key, tenant_of
from app.api.bodies import json_body, read_json
from app.api.deps import TenantDep
from app.api.problems import PROBLEMS
from app.api.unit_of_work import unit_of_work
from app.db import repositories
from app.errors import ServiceError
from app.responses import json_response
from app.schemas.quotes import QuoteOut, QuotePreview, QuoteRequest
from app.services import posteriors, quotes
from app.services.cpu_pool import CpuPool
from app.services.group_commit import GroupCommit, Refused
from app.services.idempotency import (
    IDEMPOTENCY_KEY_DESCRIPTION,
    IDEMPOTENCY_KEY_MAX_LENGTH,
    IDEMPOTENCY_KEY_PATTERN,
    Idempotency,
)

router = APIRouter(prefix="/v1/quotes", tags=["quotes"])


#: What the signature would declare: the key, the Idempotency-Key header and the body. The
#: handler reads them itself, because FastAPI's dependency and body machinery cost a quote more
#: than pricing it (measured: a handler declaring them that does nothing answers at 56% of the
#: no-op rate; one reading them by hand at 95%).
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
        },
    ],
    "requestBody": {
        "required": True,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/QuoteRequest"}}},
    },
    "security": [{"HTTPBearer": []}],
}


_IDEMPOTENCY_KEY = TypeAdapter(
    Annotated[
        str,
        StringConstraints(max_length=IDEMPOTENCY_KEY_MAX_LENGTH, pattern=IDEMPOTENCY_KEY_PATTERN),
    ]
)


_BOOLEAN = TypeAdapter(bool)

T = TypeVar("T")


def _checked(adapter: TypeAdapter[T], value: str, loc: tuple[str, str]) -> T:
    """A parameter read by hand, checked as a declared one is (a 422 naming `loc`)."""
    try:
        return adapter.validate_python(value)
    except ValidationError as exc:
        errors = [{**error, "loc": loc} for error in exc.errors(include_url=False)]
        raise RequestValidationError(errors) from exc


def _dry_run(request: Request) -> bool:
    """The dry_run query parameter, read as FastAPI reads a bool."""
    value = request.query_params.get("dry_run")
    return False if value is None else _checked(_BOOLEAN, value, ("query", "dry_run"))


def _idempotency_key(request: Request) -> str | None:
    """The Idempotency-Key header, checked as the other routes' declared Header is."""
    key = request.headers.get("idempotency-key")
    if key is not None:
        _checked(_IDEMPOTENCY_KEY, key, ("header", "Idempotency-Key"))
    return key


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
                return json_response(quotes.price_quote(session, tenant, body))

        return await _priced(preview)

    def unit(session: Session, on_the_loop: bool) -> Response | Refused:
        def produce() -> tuple[int, bytes, dict[str, str]]:
            quote = quotes.create_quote(session, tenant, body)
            return 201, quote.body, {"Location": f"/v1/quotes/{quote.quote_id}"}

        queued = repositories.queued_quotes(session)
        try:
            with _share(on_the_loop):
                return idempotency.respond(session, tenant, produce)
        except (ServiceError, quotes.QuoteOffTheLoop) as exc:
            # A quote is queued, and its idempotency record added, only once it is priced:
            # an error before that (unknown vehicle, not priceable, a reused key, figures to
            # compute off the loop) wrote nothing, and its neighbours need not be rerun.
            if repositories.queued_quotes(session) == queued and not session.new:
                return Refused(exc)
            raise

    # Quotes that arrive together are stored in one transaction (services.group_commit), in
    # the order of their idempotency records' keys, the only rows a quote locks.
    commits: GroupCommit = request.app.state.quote_commits

    async def issue(on_the_loop: bool) -> Response:
        return await commits.submit(
            functools.partial(unit, on_the_loop=on_the_loop),
            needs=(tenant.id, body.vehicle_id),
            order=f"{tenant.id}:{idempotency.key or ''}",
        )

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
    if length is None or not length.isdigit() or int(length) > pool.inline_bytes:
        return await read_json(
            request, QuoteRequest, None if dry_run else _idempotency_key(request)
        )
    raw = await request.body()
    idempotency = Idempotency.of(None if dry_run else _idempotency_key(request), request, raw)
    return json_body(QuoteRequest, raw, content_type), idempotency


@router.get("/{quote_id}", operation_id="read_quote", response_model=QuoteOut, responses=PROBLEMS)
async def read_quote(
    quote_id: Annotated[str, Path(pattern=quotes.QUOTE_ID_PATTERN, description="The quote's id.")],
    request: Request,
    tenant: TenantDep,
) -> QuoteOut:
    """A stored quote, as issued."""
    with unit_of_work(request) as session:
        return quotes.read_quote(session, tenant, quote_id)
