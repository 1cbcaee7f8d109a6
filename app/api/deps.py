"""The routes' dependencies, as Annotated types (all async, so they cost no thread hop)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Header, Query, Request

from app.api.auth import authenticated
from app.config import Settings
from app.services.idempotency import (
    IDEMPOTENCY_KEY_DESCRIPTION,
    IDEMPOTENCY_KEY_MAX_LENGTH,
    IDEMPOTENCY_KEY_PATTERN,
    Idempotency,
)
from app.services.pagination import CURSOR_PATTERN
from app.services.tenants import TenantRef


async def app_settings(request: Request) -> Settings:
    """The settings the app was created with."""
    settings: Settings = request.app.state.settings
    return settings


SettingsDep = Annotated[Settings, Depends(app_settings)]

TenantDep = Annotated[TenantRef, Depends(authenticated)]
"""The tenant of the request's API key: a 401 before anything of the body is read without a
known one."""


async def raw_body(request: Request, _: TenantDep) -> bytes:
    """The request body as sent (read once, after the key: depending on `TenantDep` makes
    that so whatever order a route declares its parameters in)."""
    return await request.body()


BodyDep = Annotated[bytes, Depends(raw_body)]


IdempotencyKeyDep = Annotated[
    str | None,
    Header(
        alias="Idempotency-Key",
        max_length=IDEMPOTENCY_KEY_MAX_LENGTH,
        pattern=IDEMPOTENCY_KEY_PATTERN,
        description=IDEMPOTENCY_KEY_DESCRIPTION,
    ),
]
"""The Idempotency-Key header alone (for a route that hashes its body as it streams)."""


async def idempotency(
    request: Request, _: TenantDep, idempotency_key: IdempotencyKeyDep = None
) -> Idempotency:
    body = b"" if idempotency_key is None else await request.body()
    return Idempotency.of(idempotency_key, request, body)


IdempotencyDep = Annotated[Idempotency, Depends(idempotency)]


@dataclass(frozen=True)
class PageParams:
    limit: int
    cursor: str | None


async def page_params(
    limit: Annotated[int, Query(ge=1, le=200, description="Items per page.")] = 50,
    cursor: Annotated[
        str | None,
        Query(pattern=CURSOR_PATTERN, description="next_cursor of the previous page."),
    ] = None,
) -> PageParams:
    return PageParams(limit, cursor)


PageDep = Annotated[PageParams, Depends(page_params)]
