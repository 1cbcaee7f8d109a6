"""Authentication: the bearer key of a request, and its tenant (one function for every route).

The key is read from `Authorization: Bearer <key>` and its tenant found before anything of the
request's body is read: a request without a known key is a 401 whatever body it announces.
`authenticated` is the dependency every route takes (the quote route, which reads its request
by hand, calls `tenant_of` itself): a key the process's cache has accepted costs no query
(`services.tenants.KeyCache`), another is looked up in a read session of its own.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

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


def tenant_of(request: Request, key: str) -> TenantRef:
    """The key's tenant (a 401 if the key is unknown or revoked): from the cache, else looked
    up in a read session of its own (never a writing one: on SQLite that would take the write
    lock for a key lookup)."""
    state = request.app.state
    cache: KeyCache = state.key_cache
    if (tenant := cache.get(key_sha256(key))) is not None:
        return tenant
    with state.sessions() as own:
        return authenticate(own, key, cache)


async def authenticated(
    request: Request, _: Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)]
) -> TenantRef:
    """The request's tenant, before anything of its body is read: a request without a key,
    or with one that is unknown or revoked, is a 401 whatever body it announces, and none of
    that body is received."""
    return tenant_of(request, bearer_key(request))
