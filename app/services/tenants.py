"""Tenants and API keys: keys are random, shown once, and stored only as their SHA-256."""

from __future__ import annotations

import hashlib
import hmac
import secrets
from typing import Any

from sqlalchemy.orm import Session

from app.db import repositories
from app.db.tables import ApiKey, Tenant
from app.errors import ConflictError, UnauthenticatedError

KEY_PREFIX = "rpk_"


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


def authenticate(session: Session, key: str | None) -> Tenant:
    """The tenant whose key this is; UnauthenticatedError otherwise."""
    if not key:
        raise UnauthenticatedError("send the API key as 'Authorization: Bearer <key>'")
    digest = key_sha256(key)
    found = repositories.api_key_with_tenant(session, digest)
    # The row is found by the hash of the key, which a caller cannot steer byte by byte; the
    # final comparison is constant-time all the same.
    if found is None or not hmac.compare_digest(digest, found[0].key_sha256):
        raise UnauthenticatedError("unknown or revoked API key")
    return found[1]


def bootstrap_first_tenant(session: Session, configured_key: str | None) -> str | None:
    """On a database with no tenant, create "default"; return its key if it was generated."""
    if repositories.count_tenants(session) > 0:
        return None
    _, key = create_tenant(session, "default", key=configured_key)
    return None if configured_key else key
