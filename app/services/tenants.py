"""Tenants and API keys: keys are random, shown once, and stored only as their SHA-256."""

from __future__ import annotations

import hashlib
import hmac
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sqlalchemy.orm import Session

from app.db import repositories
from app.db.tables import ApiKey, Tenant
from app.errors import ConflictError, UnauthenticatedError

KEY_PREFIX = "rpk_"
#: The answer to a request without a bearer key, wherever that is found out.
MISSING_KEY = "send the API key as 'Authorization: Bearer <key>'"


def key_sha256(key: str) -> str:
    """The stored form of a key. Keys carry 256 random bits, so a fast hash is enough."""
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def generate_key() -> str:
    """A new API key."""
    return KEY_PREFIX + secrets.token_urlsafe(32)


def create_tenant(
    session: Session,
    name: str,
    *,
    key: str | None = None,
    state_space: dict[str, Any] | None = None,
) -> tuple[Tenant, str]:
    """A new tenant with one API key (generated unless given); returns the key in clear."""
    if repositories.get_tenant_by_name(session, name) is not None:
        raise ConflictError(f"a tenant named {name!r} exists already")
    key = key or generate_key()
    tenant = Tenant(name=name, state_space=state_space)
    session.add(tenant)
    session.flush()
    session.add(ApiKey(tenant_id=tenant.id, key_sha256=key_sha256(key), label="initial"))
    session.flush()
    return tenant, key


@dataclass(frozen=True, slots=True)
class TenantRef:
    """What a request knows of its tenant. Tenants are never changed once created, so this
    may outlive the session it was read in."""

    id: int
    name: str
    state_space: dict[str, Any] | None

    @classmethod
    def of(cls, tenant: Tenant) -> TenantRef:
        return cls(tenant.id, tenant.name, tenant.state_space)


class KeyCache:
    """Accepted keys, by hash, for `ttl_s` seconds: an authenticated request then costs no
    query. The price is that a key revoked in the database keeps working for up to `ttl_s`
    in each process that accepted it just before; `ttl_s = 0` turns the cache off. Refused
    keys are never cached, so a new key works at once. At most `max_entries` keys are held
    (the oldest goes first)."""

    def __init__(
        self,
        ttl_s: float,
        *,
        max_entries: int = 10_000,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.ttl_s = ttl_s
        self.max_entries = max_entries
        self._clock = clock
        self._entries: dict[str, tuple[float, TenantRef]] = {}

    def get(self, digest: str) -> TenantRef | None:
        entry = self._entries.get(digest)
        if entry is None:
            return None
        if self._clock() >= entry[0]:
            del self._entries[digest]
            return None
        return entry[1]

    def put(self, digest: str, tenant: TenantRef) -> None:
        if self.ttl_s <= 0:
            return
        if len(self._entries) >= self.max_entries:
            self._entries.pop(next(iter(self._entries)))
        self._entries[digest] = (self._clock() + self.ttl_s, tenant)


def authenticate(session: Session, key: str | None, cache: KeyCache | None = None) -> TenantRef:
    """The tenant whose key this is; UnauthenticatedError otherwise."""
    if not key:
        raise UnauthenticatedError(MISSING_KEY)
    digest = key_sha256(key)
    if cache is not None and (tenant := cache.get(digest)) is not None:
        return tenant
    found = repositories.api_key_with_tenant(session, digest)
    # The row is found by the hash of the key, which a caller cannot steer byte by byte; the
    # final comparison is constant-time all the same.
    if found is None or not hmac.compare_digest(digest, found[0].key_sha256):
        raise UnauthenticatedError("unknown or revoked API key")
    tenant = TenantRef.of(found[1])
    if cache is not None:
        cache.put(digest, tenant)
    return tenant


def bootstrap_first_tenant(session: Session, configured_key: str | None) -> str | None:
    """On a database with no tenant, create "default"; return its key if it was generated.

    Every process of the service runs this as it starts, often all at once: the transaction
    first takes the bootstrap lock (`repositories.lock_bootstrap`), so the others wait for the
    one that creates the tenant and then find it."""
    repositories.lock_bootstrap(session)
    if repositories.count_tenants(session) > 0:
        return None
    _, key = create_tenant(session, "default", key=configured_key)
    return None if configured_key else key
