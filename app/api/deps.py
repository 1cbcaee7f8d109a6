"""Dependencies (all async, so they cost no thread hop), and the per-request unit of work."""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Annotated, TypeVar

import orjson
from fastapi import Depends, Header, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel, StringConstraints, TypeAdapter, ValidationError
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session
from starlette.responses import Response

from app.config import Settings
from app.db import repositories
from app.db.tables import IdempotencyRecord
from app.errors import (
    ConflictError,
    FieldIssue,
    InvalidInputError,
    UnauthenticatedError,
    unreadable_body,
)
from app.services.profiles import CURSOR_PATTERN
from app.services.tenants import MISSING_KEY, KeyCache, TenantRef, authenticate, key_sha256


async def app_settings(request: Request) -> Settings:
    """The settings the app was created with."""
    settings: Settings = request.app.state.settings
    return settings


SettingsDep = Annotated[Settings, Depends(app_settings)]

_bearer = HTTPBearer(auto_error=False, description="An API key: `Authorization: Bearer <key>`.")


async def api_key(
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> str | None:
    """The bearer token sent: a missing one is refused at once (before the body is parsed),
    a wrong one inside the unit of work."""
    if credentials is None:
        raise UnauthenticatedError(MISSING_KEY)
    return credentials.credentials


def bearer_key(request: Request) -> str:
    """What `api_key` gives, read by hand (for a route that declares no dependencies)."""
    scheme, _, credentials = request.headers.get("authorization", "").partition(" ")
    if scheme.lower() != "bearer" or not credentials.strip():
        raise UnauthenticatedError(MISSING_KEY)
    return credentials.strip()


ApiKeyDep = Annotated[str | None, Depends(api_key)]


@contextmanager
def unit_of_work(
    request: Request, key: str | None, *, write: bool = False
) -> Iterator[tuple[Session, TenantRef]]:
    """One unit of work per request: authenticate, then commit on success, roll back on error.

    Handlers are coroutines that run it inline and return inside it, so the commit happens
    before the response is sent: a client never sees a success whose data was not stored.
    Nothing in it awaits, so a worker's requests run their transactions one after another;
    concurrency comes from more workers (processes), which the row locks (PostgreSQL) and
    BEGIN IMMEDIATE (SQLite) keep correct. Running handlers in the thread pool instead was
    measured at half the quote throughput (thread hops and GIL hand-offs cost more than the
    short database waits they would overlap), and is why session and tenant are not
    dependencies either. Quotes share theirs in a group commit (services.group_commit).
    `write` marks a transaction that will write: on SQLite it takes the write lock at its
    start, so that no read-modify-write loses an update.
    """
    state = request.app.state
    session: Session = (state.write_sessions if write else state.sessions)()
    try:
        tenant = authenticate(session, key, state.key_cache)
        yield session, tenant
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def authenticated(request: Request, key: str | None) -> TenantRef:
    """The key's tenant, for a handler whose unit of work runs elsewhere (a group commit).
    A key the cache knows costs no query and no session."""
    cache: KeyCache = request.app.state.key_cache
    if key and (tenant := cache.get(key_sha256(key))) is not None:
        return tenant
    with unit_of_work(request, key) as (_, tenant):
        return tenant


def json_response(
    model: BaseModel, status_code: int = 200, headers: dict[str, str] | None = None
) -> Response:
    """A model as a JSON response (orjson); the route's response_model documents the schema."""
    return Response(
        orjson.dumps(model.model_dump(mode="json")),
        status_code=status_code,
        media_type="application/json",
        headers=headers,
    )


async def raw_body(request: Request) -> bytes:
    """The request body as sent (read once; FastAPI reuses it for body models)."""
    return await request.body()


BodyDep = Annotated[bytes, Depends(raw_body)]


IDEMPOTENCY_KEY_MAX_LENGTH = 255
#: An Idempotency-Key is 1 to 255 printable ASCII characters (a structured-field string, as
#: the IETF draft has it): no control characters (PostgreSQL refuses a NUL in text), and no
#: bytes past ASCII, which the server hands over as Latin-1 whatever the client meant.
IDEMPOTENCY_KEY_PATTERN = r"^[\x20-\x7E]+$"
IDEMPOTENCY_KEY_DESCRIPTION = (
    "Makes a retried POST safe: the same key and body return the stored response; the same "
    "key with another body is a 422. 1 to 255 printable ASCII characters."
)
_IDEMPOTENCY_KEY = TypeAdapter(
    Annotated[
        str,
        StringConstraints(max_length=IDEMPOTENCY_KEY_MAX_LENGTH, pattern=IDEMPOTENCY_KEY_PATTERN),
    ]
)
M = TypeVar("M", bound=BaseModel)


@dataclass(frozen=True)
class Idempotency:
    """The Idempotency-Key of a POST and a hash of what was asked."""

    key: str | None
    request_sha256: str

    def respond(
        self,
        session: Session,
        tenant: TenantRef,
        produce: Callable[[], tuple[int, BaseModel, dict[str, str]]],
    ) -> Response:
        """The stored response of an earlier identical request, or a new one, stored.

        Same key and same request: the stored response. Same key, another request: 422.
        """
        if self.key is not None:
            record = repositories.get_idempotency_record(session, tenant.id, self.key)
            if record is not None:
                if record.request_sha256 != self.request_sha256:
                    raise InvalidInputError(
                        "Idempotency-Key was used before with a different request",
                        [FieldIssue("Idempotency-Key", "reused with a different request")],
                    )
                return Response(
                    record.body,
                    status_code=record.status_code,
                    media_type="application/json",
                    headers={**record.headers, "Idempotent-Replayed": "true"},
                )
        status, model, headers = produce()
        response = json_response(model, status, headers)
        if self.key is not None:
            session.add(
                IdempotencyRecord(
                    tenant_id=tenant.id,
                    key=self.key,
                    request_sha256=self.request_sha256,
                    status_code=status,
                    headers=headers,
                    body=bytes(response.body),
                )
            )
            try:
                session.flush()
            except IntegrityError as exc:
                raise ConflictError(
                    "a request with this Idempotency-Key is being processed; retry it",
                    [FieldIssue("Idempotency-Key", "in use by a concurrent request")],
                ) from exc
        return response


async def idempotency(
    request: Request,
    idempotency_key: Annotated[
        str | None,
        Header(
            alias="Idempotency-Key",
            max_length=IDEMPOTENCY_KEY_MAX_LENGTH,
            pattern=IDEMPOTENCY_KEY_PATTERN,
            description=IDEMPOTENCY_KEY_DESCRIPTION,
        ),
    ] = None,
) -> Idempotency:
    if idempotency_key is None:
        return Idempotency(None, "")  # nothing to compare with: skip hashing the body
    body = await request.body()
    digest = hashlib.sha256()
    digest.update(request.method.encode() + b" " + request.url.path.encode() + b"\n")
    digest.update(body)
    return Idempotency(idempotency_key, digest.hexdigest())


IdempotencyDep = Annotated[Idempotency, Depends(idempotency)]


async def idempotency_of(request: Request) -> Idempotency:
    """What `idempotency` gives, read by hand (for a route that declares no dependencies)."""
    key = request.headers.get("idempotency-key")
    if key is not None:
        try:
            _IDEMPOTENCY_KEY.validate_python(key)  # the rule the Header declares elsewhere
        except ValidationError as exc:
            errors = [
                {**error, "loc": ("header", "Idempotency-Key")}
                for error in exc.errors(include_url=False)
            ]
            raise RequestValidationError(errors) from exc
    return await idempotency(request, key)


def require_json(content_type: str | None) -> None:
    """Refuse a body whose Content-Type says it is not JSON: a body is JSON when its
    Content-Type is application/json or application/*+json, or when it has none."""
    media = (content_type or "application/json").split(";")[0].strip().lower()
    if not (
        media == "application/json"
        or (media.startswith("application/") and media.endswith("+json"))
    ):
        raise unreadable_body(f"Content-Type {media!r}: send application/json")


def json_body(model: type[M], body: bytes, content_type: str | None) -> M:
    """The body parsed into `model` in one pass (pydantic from the bytes); errors as FastAPI
    reports them for a declared body (`require_json` says which bodies are JSON). Every JSON
    route reads its body so, after its key: a request without one is a 401 whatever its body."""
    require_json(content_type)
    try:
        return model.model_validate_json(body)
    except ValidationError as exc:
        errors = [
            {**error, "loc": ("body", *error["loc"])} for error in exc.errors(include_url=False)
        ]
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
