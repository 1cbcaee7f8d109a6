"""Identifiers: one rule (`app.schemas.common`), refused where new, still read where stored."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from hypothesis import given
from hypothesis import strategies as st

from app.config import Settings
from app.db.engine import make_engine, make_session_factory, make_write_engine
from app.schemas.common import IDENTIFIER_MAX_LENGTH, is_identifier
from app.schemas.trips import StateCountsRequest
from app.services import ingest
from app.services.tenants import authenticate
from tests.app.conftest import TenantKey
from tests.app.test_quotes import QUOTE
from tests.app.test_state_counts import SPARSE
from tests.app.trips import simulated_trips

ALPHABET = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789._:-"


@given(st.text(alphabet=ALPHABET + " /é\x00", max_size=IDENTIFIER_MAX_LENGTH + 2))
def test_the_rule_is_the_allowed_characters_not_only_dots_and_at_most_128(text: str) -> None:
    expected = (
        0 < len(text) <= IDENTIFIER_MAX_LENGTH
        and all(ch in ALPHABET for ch in text)
        and set(text) != {"."}
    )
    assert is_identifier(text) == expected


@pytest.mark.parametrize("bad", ["...", "..", ".", "veh 1", "a" * 129])
def test_a_new_vehicle_or_trip_id_that_breaks_the_rule_is_a_422_naming_it(
    client: TestClient, tenant: TenantKey, bad: str
) -> None:
    body = simulated_trips(1, seed=5)[0]
    if bad not in (".", ".."):  # those two never reach the service as a segment
        response = client.post(f"/v1/vehicles/{bad}/trips", json=body, headers=tenant.headers)
        assert response.status_code == 422, response.text
        assert [e["field"] for e in response.json()["errors"]] == ["path.vehicle_id"]
    response = client.post(
        "/v1/vehicles/car-ids/trips", json={**body, "trip_id": bad}, headers=tenant.headers
    )
    assert response.status_code == 422, response.text
    assert [e["field"] for e in response.json()["errors"]] == ["trip_id"]
    assert client.get("/v1/vehicles/car-ids/profile", headers=tenant.headers).status_code == 404


def test_a_vehicle_stored_under_an_id_of_dots_stays_readable(
    client: TestClient, tenant: TenantKey, settings: Settings
) -> None:
    """As 0.1.0 stored it (its rule allowed "..."): posted by the service's own use case."""
    engine = make_engine(settings.database_url)
    try:
        with make_session_factory(make_write_engine(engine)).begin() as session:
            ref = authenticate(session, tenant.key)
            request = StateCountsRequest.model_validate(SPARSE)
            upload = ingest.count_state_counts(
                request,
                max_intervals=settings.max_intervals,
                density_bin_veh_per_km=settings.density_bin_veh_per_km,
            )
            ingest.post_state_counts(session, ref, "...", upload)
    finally:
        engine.dispose()
    assert client.get("/v1/vehicles/.../profile", headers=tenant.headers).status_code == 200
    assert client.get("/v1/vehicles/.../profiles", headers=tenant.headers).status_code == 200
    quote = client.post("/v1/quotes", json={**QUOTE, "vehicle_id": "..."}, headers=tenant.headers)
    assert quote.status_code == 201, quote.text
    listed = client.get("/v1/vehicles/.../quotes", headers=tenant.headers).json()
    assert [q["quote_id"] for q in listed["items"]] == [quote.json()["quote_id"]]
    more = client.post("/v1/vehicles/.../state-counts", json=SPARSE, headers=tenant.headers)
    assert more.status_code == 422  # nothing new under the old rule
