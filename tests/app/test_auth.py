"""API keys, tenant isolation and the first-start bootstrap."""

from __future__ import annotations

import subprocess
import sys

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, update

from app.config import Settings
from app.db.base import utc_now
from app.db.engine import make_engine, make_session_factory, make_write_engine
from app.db.tables import ApiKey
from app.errors import UnauthenticatedError
from app.main import create_app
from app.services.tenants import KeyCache, TenantRef, authenticate, key_sha256
from tests.app.conftest import ROOT, TenantKey
from tests.app.trips import simulated_trips

SOLVE = {"alpha": 0.02, "beta": 0.34, "p0": 0.9, "p3": 0.01}


def test_every_v1_call_needs_a_valid_key(client: TestClient) -> None:
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "Basic abc"}):
        response = client.post("/v1/model/solve", json=SOLVE, headers=headers)
        assert response.status_code == 401
        assert response.headers["content-type"] == "application/problem+json"
        assert response.headers["www-authenticate"] == "Bearer"
    assert client.get("/v1/vehicles/x/profile").status_code == 401
    assert client.get("/healthz").status_code == 200


def test_another_tenants_data_answers_404(
    client: TestClient, tenant: TenantKey, other_tenant: TenantKey
) -> None:
    body = simulated_trips(1, seed=4)[0]
    assert (
        client.post("/v1/vehicles/shared-vin/trips", json=body, headers=tenant.headers).status_code
        == 201
    )
    assert (
        client.get("/v1/vehicles/shared-vin/profile", headers=other_tenant.headers).status_code
        == 404
    )
    quote = client.post(
        "/v1/quotes",
        headers=tenant.headers,
        json={
            "vehicle_id": "shared-vin",
            "currency": "EUR",
            "exposure": {"trips_per_year": 100},
            "severity": {"mean": 1000},
        },
    ).json()
    assert (
        client.get(f"/v1/quotes/{quote['quote_id']}", headers=other_tenant.headers).status_code
        == 404
    )
    # The same vehicle id is another vehicle for the other tenant.
    assert (
        client.post(
            "/v1/vehicles/shared-vin/trips", json=body, headers=other_tenant.headers
        ).status_code
        == 201
    )


def test_keys_are_stored_hashed(database_url: str, tenant: TenantKey) -> None:
    engine = make_engine(database_url)
    with make_session_factory(engine)() as session:
        stored = list(session.scalars(select(ApiKey.key_sha256)))
    engine.dispose()
    assert tenant.key not in stored
    assert all(len(value) == 64 for value in stored)


def test_bootstrap_key_from_settings_works(client: TestClient) -> None:
    response = client.post(
        "/v1/model/solve",
        json=SOLVE,
        headers={"Authorization": "Bearer bootstrap-test-key-0123456789abcdef"},
    )
    assert response.status_code == 200


def test_first_start_without_a_key_generates_and_prints_one(
    tmp_path: object, capfd: object
) -> None:
    import pytest

    assert isinstance(capfd, pytest.CaptureFixture)
    url = f"sqlite:///{tmp_path}/fresh.db"
    with TestClient(create_app(Settings(database_url=url))) as fresh:
        printed = capfd.readouterr().err
        key = printed.strip().splitlines()[-1].strip()
        assert key.startswith("rpk_")
        ok = fresh.post("/v1/model/solve", json=SOLVE, headers={"Authorization": f"Bearer {key}"})
        assert ok.status_code == 200
    with TestClient(create_app(Settings(database_url=url))):
        assert "API key" not in capfd.readouterr().err  # printed once, never again


def test_create_tenant_command_prints_a_working_key(tmp_path: object) -> None:
    url = f"sqlite:///{tmp_path}/cli.db"
    env = {"RISKPRICING_DATABASE_URL": url, "PATH": ""}
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", "create-tenant", "acme"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    key = result.stdout.strip().splitlines()[-1]
    again = subprocess.run(
        [sys.executable, "-m", "app.cli", "create-tenant", "acme"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
    )
    assert again.returncode == 1
    assert "exists" in again.stderr
    with TestClient(create_app(Settings(database_url=url))) as service:
        response = service.post(
            "/v1/model/solve", json=SOLVE, headers={"Authorization": f"Bearer {key}"}
        )
        assert response.status_code == 200


def test_a_bad_body_without_a_key_is_a_401_not_a_422(client: TestClient) -> None:
    response = client.post(
        "/v1/vehicles/x/trips", content=b"{not json", headers={"Content-Type": "application/json"}
    )
    assert response.status_code == 401


def test_a_bad_quote_without_a_key_is_a_401(client: TestClient) -> None:
    response = client.post("/v1/quotes", json={"nonsense": True})
    assert response.status_code == 401


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def revoke(database_url: str, key: str) -> None:
    engine = make_write_engine(make_engine(database_url))
    with make_session_factory(engine).begin() as session:
        session.execute(
            update(ApiKey).where(ApiKey.key_sha256 == key_sha256(key)).values(revoked_at=utc_now())
        )
    engine.dispose()


def test_a_revoked_key_stops_working_within_the_cache_ttl(
    database_url: str, tenant: TenantKey
) -> None:
    clock = FakeClock()
    cache = KeyCache(5.0, clock=clock)
    engine = make_engine(database_url)
    sessions = make_session_factory(engine)
    try:
        with sessions() as session:
            accepted = authenticate(session, tenant.key, cache)
        assert accepted.name == tenant.name
        revoke(database_url, tenant.key)
        clock.now += 4.9
        with sessions() as session:
            assert authenticate(session, tenant.key, cache) == accepted  # still cached
        clock.now += 0.1
        with sessions() as session, pytest.raises(UnauthenticatedError):
            authenticate(session, tenant.key, cache)
        with sessions() as session, pytest.raises(UnauthenticatedError):
            authenticate(session, tenant.key, cache)  # refusals are not cached either way
    finally:
        engine.dispose()


def test_without_the_cache_a_revoked_key_is_refused_at_once(
    settings: Settings, tenant: TenantKey
) -> None:
    uncached = settings.model_copy(update={"auth_cache_ttl_s": 0.0})
    with TestClient(create_app(uncached), raise_server_exceptions=False) as client:
        assert client.post("/v1/model/solve", json=SOLVE, headers=tenant.headers).status_code == 200
        revoke(settings.database_url, tenant.key)
        assert client.post("/v1/model/solve", json=SOLVE, headers=tenant.headers).status_code == 401


def test_the_key_cache_is_bounded_and_ttl_zero_holds_nothing() -> None:
    clock = FakeClock()
    cache = KeyCache(60.0, max_entries=2, clock=clock)
    tenants = [TenantRef(i, f"t{i}", None) for i in range(5)]
    for i, tenant in enumerate(tenants[:3]):
        cache.put(f"digest-{i}", tenant)
    assert cache.get("digest-0") is None  # the oldest went first
    assert [cache.get(f"digest-{i}") for i in (1, 2)] == tenants[1:3]
    assert cache.get("digest-1") == tenants[1]  # now digest-2 is the least recently used
    cache.put("digest-3", tenants[3])
    assert cache.get("digest-2") is None
    assert [cache.get(f"digest-{i}") for i in (1, 3)] == [tenants[1], tenants[3]]
    # Expired keys go before live ones, however recently used: digest-1, accepted at 0 s and
    # read at 59 s, has expired at 60 s, and makes room for digest-4 rather than digest-3,
    # accepted again at 30 s and not read since.
    start = clock.now
    clock.now = start + 30.0
    cache.put("digest-3", tenants[3])
    clock.now = start + 59.0
    assert cache.get("digest-1") == tenants[1]
    clock.now = start + 60.0
    cache.put("digest-4", tenants[4])
    assert [cache.get(f"digest-{i}") for i in (1, 3, 4)] == [None, tenants[3], tenants[4]]
    off = KeyCache(0.0, clock=clock)
    off.put("digest", tenants[0])
    assert off.get("digest") is None
