"""Authentication: the bearer key of a request, and its tenant (one function for every route).

The key is read from `Authorization: Bearer <key>` before anything else of the request: a
request without one is a 401 whatever its body. Its tenant comes from `tenant_of`, which the
unit of work and the quote path both call: a key the process's cache has accepted costs no
query (`services.tenants.KeyCache`), another is looked up in the request's session, or in a
read session of its own for a route whose unit of work runs elsewhere (a group commit).
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from app.errors import UnauthenticatedError
from app.services.tenants import MISSING_KEY, KeyCache, TenantRef, authenticate, key_sha256

#: Declares the scheme in the OpenAPI document; the key itself is read by `bearer_key`.
BEARER = HTTPBearer(auto_error=False, description="An API key: `Authorization: Bearer <key>`.")


def bearer_key(request: Request) -> str:
    """The request's bearer key; a 401 if it has none."""
    scheme, _, credentials = request.headers.get("authorization", "").partition(" ")
    if scheme.lower() != "bearer" or not credentials.strip():
        raise UnauthenticatedError(MISSING_KEY)
    return credentials.strip()


async def api_key(
    request: Request, _: Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)]
) -> str:
    """`bearer_key` as a dependency (which documents the security scheme)."""
    return bearer_key(request)


def tenant_of(request: Request, key: str, session: Session | None = None) -> TenantRef:
    """The key's tenant (a 401 if the key is unknown or revoked): from the cache, else looked
    up in `session`, or in a read session of its own when none is given."""
    state = request.app.state
    cache: KeyCache = state.key_cache
    if session is not None:
        return authenticate(session, key, cache)
    if (tenant := cache.get(key_sha256(key))) is not None:
        return tenant
    with state.sessions() as own:
        return authenticate(own, key, cache)
