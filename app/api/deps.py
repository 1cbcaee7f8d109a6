"""Dependencies: settings, the per-request unit of work, the caller's tenant, idempotency."""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Annotated

import orjson
from fastapi import Depends, Header, Query, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session
from starlette.responses import Response

from app.config import Settings, get_settings
from app.db import repositories
from app.db.tables import IdempotencyRecord, Tenant
from app.errors import ConflictError, FieldIssue, InvalidInputError
from app.services.tenants import authenticate

SettingsDep = Annotated[Settings, Depends(get_settings)]


def get_session(request: Request) -> Iterator[Session]:
    """One unit of work per request: commit on success, roll back on any error.

    Declared with scope="function", so the commit happens before the response is sent: a
    client never sees a success whose data was not stored.
    """
    session: Session = request.app.state.sessions()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


SessionDep = Annotated[Session, Depends(get_session, scope="function")]

_bearer = HTTPBearer(auto_error=False, description="An API key: `Authorization: Bearer <key>`.")


def current_tenant(
    session: SessionDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> Tenant:
    """The tenant of the API key (401 without a valid one)."""
    return authenticate(session, credentials.credentials if credentials else None)


TenantDep = Annotated[Tenant, Depends(current_tenant)]


async def raw_body(request: Request) -> bytes:
    """The request body as sent (read once; FastAPI reuses it for body models)."""
    return await request.body()


BodyDep = Annotated[bytes, Depends(raw_body)]


@dataclass(frozen=True)
class Idempotency:
    """The Idempotency-Key of a POST and a hash of what was asked."""

    key: str | None
    request_sha256: str

    def respond(
        self,
        session: Session,
        tenant: Tenant,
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
        body = orjson.dumps(model.model_dump(mode="json"))
        if self.key is not None:
            session.add(
                IdempotencyRecord(
                    tenant_id=tenant.id,
                    key=self.key,
                    request_sha256=self.request_sha256,
                    status_code=status,
                    headers=headers,
                    body=body,
                )
            )
            try:
                session.flush()
            except IntegrityError as exc:
                raise ConflictError(
                    "a request with this Idempotency-Key is being processed; retry it",
                    [FieldIssue("Idempotency-Key", "in use by a concurrent request")],
                ) from exc
        return Response(body, status_code=status, media_type="application/json", headers=headers)


async def idempotency(
    request: Request,
    idempotency_key: Annotated[
        str | None,
        Header(
            alias="Idempotency-Key",
            max_length=255,
            description="Makes a retried POST safe: the same key and body return the stored "
            "response; the same key with another body is a 422.",
        ),
    ] = None,
) -> Idempotency:
    body = await request.body()
    digest = hashlib.sha256()
    digest.update(request.method.encode() + b" " + request.url.path.encode() + b"\n")
    digest.update(body)
    return Idempotency(idempotency_key, digest.hexdigest())


IdempotencyDep = Annotated[Idempotency, Depends(idempotency)]


@dataclass(frozen=True)
class PageParams:
    limit: int
    cursor: str | None


def page_params(
    limit: Annotated[int, Query(ge=1, le=200, description="Items per page.")] = 50,
    cursor: Annotated[
        str | None, Query(max_length=32, description="next_cursor of the previous page.")
    ] = None,
) -> PageParams:
    return PageParams(limit, cursor)


PageDep = Annotated[PageParams, Depends(page_params)]
