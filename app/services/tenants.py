"""Tenants and API keys: keys are random, shown once, and stored only as their SHA-256."""

from __future__ import annotations

import hashlib
import hmac
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

from cachetools import TTLCache
from sqlalchemy.orm import Session

from app.config import Settings
from app.db import repositories, versioned
from app.db.tables import ApiKey, Tenant
from app.errors import ConflictError, UnauthenticatedError
from app.schemas.common import ModelFamily, StateSpaceConfig
from app.schemas.tenants import TenantOut, TenantPatch
from app.services.state_spaces import resolved, space_from_config
from models import StateSpace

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
    model_family: ModelFamily = "paper",
) -> tuple[Tenant, str]:
    """A new tenant with one API key (generated unless given); returns the key in clear."""
    if repositories.get_tenant_by_name(session, name) is not None:
        raise ConflictError(f"a tenant named {name!r} exists already")
    key = key or generate_key()
    tenant = Tenant(name=name, state_space=state_space, model_family=model_family)
    session.add(tenant)
    session.flush()
    session.add(ApiKey(tenant_id=tenant.id, key_sha256=key_sha256(key), label="initial"))
    session.flush()
    return tenant, key


@dataclass(frozen=True, slots=True)
class TenantRef:
    """What a request knows of its tenant. A tenant's name and state space never change once
    it is created, so this may outlive the session it was read in. Its model family may
    change (`set_model_family`), so it is not here: read it in the transaction that uses it
    (`repositories.model_family`)."""

    id: int
    name: str
    state_space: dict[str, Any] | None

    @classmethod
    def of(cls, tenant: Tenant) -> TenantRef:
        return cls(tenant.id, tenant.name, tenant.state_space)


def default_space(tenant: TenantRef, settings: Settings) -> StateSpace:
    """The state space of a tenant's new vehicles: the tenant's own, or the service default."""
    config = StateSpaceConfig.model_validate(tenant.state_space or {})
    return space_from_config(config, max_intervals=settings.max_intervals)


def read_tenant(session: Session, tenant: TenantRef, settings: Settings) -> TenantOut:
    """The tenant as it sees itself."""
    row = repositories.get_tenant(session, tenant.id)
    return TenantOut(
        name=row.name,
        model_family=cast(ModelFamily, row.model_family),
        config=resolved(default_space(tenant, settings)),
        created_at=row.created_at,
    )


def set_model_family(
    session: Session, tenant: TenantRef, patch: TenantPatch, settings: Settings
) -> TenantOut:
    """Price the tenant's vehicles with another model family from now on (docs/model.md,
    section 14). Profiles
    carry both families' figures, so nothing is refitted; quotes record the family they used,
    and a calibration fitted under the other family reads as stale."""
    versioned.lock_tenant(session, tenant.id)
    repositories.get_tenant(session, tenant.id).model_family = patch.model_family
    session.flush()
    return read_tenant(session, tenant, settings)


class KeyCache:
    """Accepted keys, by hash, for `ttl_s` seconds: an authenticated request then costs no
    query. The price is that a key revoked in the database keeps working for up to `ttl_s`
    in each process that accepted it just before; `ttl_s = 0` turns the cache off. A key's
    time runs from when it was accepted, however often it is used meanwhile. Refused keys are
    never cached, so a new key works at once. At most `max_entries` keys are held: expired
    ones go first, then the least recently used.

    It is a `cachetools.TTLCache` on `clock` (tests pass a fake one). Such a cache is not
    thread-safe, and even a read changes it (the order of use), so every access holds a lock.
    Today the cache is used on the event loop's thread only (the request handlers; the quotes'
    group commit runs on that thread too, and no batch thread authenticates), so the lock is
    never contended; it keeps the cache sound for a caller on another thread. A cached lookup
    costs about 1.3 us on the development machine (0.2 us of it the lock; the dict this
    replaced took 0.1 us), against some 700 us for a quote.
    """

    def __init__(
        self,
        ttl_s: float,
        *,
        max_entries: int = 10_000,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.ttl_s = ttl_s
        self.max_entries = max_entries
        self._entries: TTLCache[str, TenantRef] | None = (
            TTLCache(maxsize=max_entries, ttl=ttl_s, timer=clock) if ttl_s > 0 else None
        )
        self._lock = threading.Lock()

    def get(self, digest: str) -> TenantRef | None:
        if self._entries is None:
            return None
        with self._lock:
            try:  # [] rather than .get(): a third of the time, on the quote path
                return self._entries[digest]
            except KeyError:  # unknown or expired
                return None

    def put(self, digest: str, tenant: TenantRef) -> None:
        if self._entries is None:
            return
        with self._lock:
            self._entries[digest] = tenant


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
