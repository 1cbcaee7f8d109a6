"""Request bodies, read by hand: after the key, streamed, and decoded where their size allows.

Every route reads its body so, so a request without a key is a 401 whatever its body, and
errors are reported as FastAPI reports them for a declared body (a 422 naming the field; a body
that is not JSON, the `body` field). `streamed_body` reads it as it arrives, hashing it for an
Idempotency-Key on the way, and keeps it in memory up to the CPU pool's inline size, in a file
beyond (`services.cpu_pool`): the route then decodes it with the pool's `run`, inline for a
small body and in the pool's process for a large one, so that no parse of a large body holds
the event loop.
"""

from __future__ import annotations

import contextlib
import hashlib
from collections.abc import AsyncIterator
from typing import Any, TypeVar

from fastapi import Request
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError

from app.errors import unreadable_body
from app.services.cpu_pool import CpuPool, SpooledBody
from app.services.idempotency import Idempotency, request_digest

M = TypeVar("M", bound=BaseModel)


@contextlib.asynccontextmanager
async def streamed_body(
    request: Request, idempotency_key: str | None = None
) -> AsyncIterator[tuple[SpooledBody, Idempotency]]:
    """The request's body as it was read (`CpuPool.spooled`: removed at the end), and the
    request's Idempotency, its body hashed as it streamed (nothing is hashed without a key)."""
    pool: CpuPool = request.app.state.cpu_pool
    digest = None if idempotency_key is None else _digest(request)
    async with pool.spooled(request.stream(), digest=digest) as body:
        sha256 = "" if digest is None else digest.hexdigest()
        yield body, Idempotency(idempotency_key, sha256, _lifetime_s(request))


def idempotency_of(request: Request, idempotency_key: str | None, body: bytes) -> Idempotency:
    """The Idempotency of a request whose body was read whole: its method, path, sorted query
    pairs and body hashed, if it has a key (else nothing is hashed, and its URL not even
    built: docs/service.md, Caches)."""
    if idempotency_key is None:
        return Idempotency(None, "", _lifetime_s(request))
    digest = _digest(request)
    digest.update(body)
    return Idempotency(idempotency_key, digest.hexdigest(), _lifetime_s(request))


def _digest(request: Request) -> hashlib._Hash:
    return request_digest(request.method, request.url.path, request.query_params.multi_items())


def _lifetime_s(request: Request) -> float:
    return float(request.app.state.settings.idempotency_ttl_s)


def media_type(content_type: str | None) -> str:
    """The media type of a Content-Type header, lower case, without its parameters (none:
    application/json)."""
    return (content_type or "application/json").split(";")[0].strip().lower()


def json_request_body(schema: str, *, also: dict[str, Any] | None = None) -> dict[str, Any]:
    """A body read by hand (after the key), documented as FastAPI would for a declared one of
    the component `schema`; `also` adds other media types it takes."""
    content = {"application/json": {"schema": {"$ref": f"#/components/schemas/{schema}"}}}
    return {"requestBody": {"required": True, "content": {**content, **(also or {})}}}


def require_json(content_type: str | None) -> None:
    """Refuse a body whose Content-Type says it is not JSON: a body is JSON when its
    Content-Type is application/json or application/*+json, or when it has none."""
    media = media_type(content_type)
    if not (
        media == "application/json"
        or (media.startswith("application/") and media.endswith("+json"))
    ):
        raise unreadable_body(f"Content-Type {media!r}: send application/json")


def json_body(model: type[M], body: bytes, content_type: str | None) -> M:
    """The body parsed into `model` (`require_json` says which bodies are JSON)."""
    require_json(content_type)
    try:
        return model.model_validate_json(body)
    except ValidationError as exc:
        errors = [
            {**error, "loc": ("body", *error["loc"])} for error in exc.errors(include_url=False)
        ]
        raise RequestValidationError(errors) from exc


async def read_json(
    request: Request, model: type[M], idempotency_key: str | None = None
) -> tuple[M, Idempotency]:
    """The request's JSON body parsed into `model` (a non-JSON Content-Type refused before any
    of it is read), and the request's Idempotency: streamed, and parsed in the CPU pool's
    process when it is large (`streamed_body`)."""
    content_type = request.headers.get("content-type")
    require_json(content_type)
    pool: CpuPool = request.app.state.cpu_pool
    async with streamed_body(request, idempotency_key) as (body, idempotency):
        return await pool.run(_parsed, body, model, content_type), idempotency


def _parsed(body: bytes, model: type[M], content_type: str | None) -> M:
    """`json_body` with the body first, as `CpuPool.run` passes it."""
    return json_body(model, body, content_type)
