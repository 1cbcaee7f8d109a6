"""The routes' parameters: their dependencies as Annotated types (all async, so they cost no
thread hop), and the Idempotency-Key header, defined once for every route that takes it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, TypeVar

from fastapi import Depends, Header, Query, Request
from fastapi.exceptions import RequestValidationError
from pydantic import StringConstraints, TypeAdapter, ValidationError

from app.api.auth import authenticated
from app.config import Settings
from app.services.pagination import CURSOR_PATTERN
from app.services.tenants import TenantRef

T = TypeVar("T")


async def app_settings(request: Request) -> Settings:
    """The settings the app was created with."""
    settings: Settings = request.app.state.settings
    return settings


SettingsDep = Annotated[Settings, Depends(app_settings)]

TenantDep = Annotated[TenantRef, Depends(authenticated)]
"""The tenant of the request's API key: a 401 before anything of the body is read without a
known one."""


class IdempotencyKey:
    """The Idempotency-Key header: 1 to 255 printable ASCII characters (a structured-field
    string, as the IETF draft has it): no control characters (PostgreSQL refuses a NUL in
    text), and no bytes past ASCII, which the server hands over as Latin-1 whatever the client
    meant. A route declares it as `IdempotencyKeyDep`; a route that reads its parameters by
    hand (POST /v1/quotes) documents it with `openapi()` and reads it with `read()`."""

    NAME = "Idempotency-Key"
    MAX_LENGTH = 255
    PATTERN = r"^[\x20-\x7E]+$"
    DESCRIPTION = (
        "Makes a retried POST safe: the same key and body return the stored response; the same "
        "key with another body is a 422. 1 to 255 printable ASCII characters."
    )
    _CHECK = TypeAdapter(Annotated[str, StringConstraints(max_length=MAX_LENGTH, pattern=PATTERN)])

    @classmethod
    def openapi(cls) -> dict[str, Any]:
        """The header's OpenAPI parameter, as FastAPI writes it for `IdempotencyKeyDep`."""
        return {
            "name": cls.NAME,
            "in": "header",
            "required": False,
            "description": cls.DESCRIPTION,
            "schema": {
                "anyOf": [
                    {"type": "string", "maxLength": cls.MAX_LENGTH, "pattern": cls.PATTERN},
                    {"type": "null"},
                ],
                "title": cls.NAME,
                "description": cls.DESCRIPTION,
            },
        }

    @classmethod
    def read(cls, request: Request) -> str | None:
        """The request's key, checked as `IdempotencyKeyDep` checks it."""
        key = request.headers.get(cls.NAME)
        if key is not None:
            checked(cls._CHECK, key, ("header", cls.NAME))
        return key


IdempotencyKeyDep = Annotated[
    str | None,
    Header(
        alias=IdempotencyKey.NAME,
        max_length=IdempotencyKey.MAX_LENGTH,
        pattern=IdempotencyKey.PATTERN,
        description=IdempotencyKey.DESCRIPTION,
    ),
]
"""The Idempotency-Key header (the body is hashed as it streams: `bodies.streamed_body`)."""


def checked(adapter: TypeAdapter[T], value: str, loc: tuple[str, str]) -> T:
    """A parameter read by hand, checked as a declared one is (a 422 naming `loc`)."""
    try:
        return adapter.validate_python(value)
    except ValidationError as exc:
        errors = [{**error, "loc": loc} for error in exc.errors(include_url=False)]
        raise RequestValidationError(errors) from exc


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
