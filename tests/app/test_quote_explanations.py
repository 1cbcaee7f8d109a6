"""Every quote explains itself: shares of the claims, elasticities, the what-ifs on alpha; and a
dry run prices without storing."""

from __future__ import annotations

import math
from typing import Any

import pytest
from fastapi.testclient import TestClient

from models import h0_elasticities
from tests.app.conftest import TenantKey
from tests.app.test_quotes import QUOTE
from tests.app.trips import SPACE, simulated_trips


@pytest.fixture
def vehicle(client: TestClient, tenant: TenantKey) -> dict[str, Any]:
    """A vehicle with trips at two densities (so p0 depends on density); its profile."""
    for index, body in enumerate(simulated_trips(6, seed=31, p3=0.05)):
        response = client.post(
            "/v1/vehicles/car-x/trips",
            json={**body, "density_veh_per_km": 10.0 if index % 2 else 40.0},
            headers=tenant.headers,
        )
        assert response.status_code == 201, response.text
    profile: dict[str, Any] = client.get(
        "/v1/vehicles/car-x/profile", headers=tenant.headers
    ).json()
    return profile


TRAFFIC = [{"share": 0.7, "density_veh_per_km": 12.0}, {"share": 0.3, "density_veh_per_km": 45.0}]


def quote(client: TestClient, tenant: TenantKey, **changes: Any) -> dict[str, Any]:
    response = client.post(
        "/v1/quotes",
        json={**QUOTE, "vehicle_id": "car-x", "traffic": TRAFFIC, **changes},
        headers=tenant.headers,
    )
    assert response.status_code == 201, response.text
    body: dict[str, Any] = response.json()
    return body


def test_without_a_prior_a_quote_says_it_is_priced_at_the_mle(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    body = quote(client, tenant)
    assert body["basis"] == "mle"
    assert body["pricing"]["basis"] == "mle"
    assert body["pricing"]["claims_per_crash"] == 1.0
    assert (body["prior_id"], body["calibration_id"], body["credibility"], body["band"]) == (
        None,
        None,
        None,
        None,
    )
    assert body["calibration_stale"] is False


def test_the_shares_of_claims_are_each_items_part_of_the_frequency(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    body = quote(client, tenant)
    results = body["traffic_results"]
    parts = [item["share"] * item["h0"] for item in results]
    shares = body["explanation"]["traffic_shares_of_claims"]
    assert shares == pytest.approx([part / sum(parts) for part in parts], rel=1e-12)
    assert math.fsum(shares) == pytest.approx(1.0, abs=1e-15)


def test_elasticities_are_the_items_exact_ones_weighted_by_their_claims(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    body = quote(client, tenant)
    results = body["traffic_results"]
    per_item = [
        h0_elasticities(
            SPACE, alpha=vehicle["alpha"], beta=vehicle["beta"], p0=item["p0"], p3=vehicle["p3"]
        )
        for item in results
    ]
    weights = body["explanation"]["traffic_shares_of_claims"]
    for name in ("alpha", "beta", "p0", "p3"):
        expected = sum(w * getattr(e, name) for w, e in zip(weights, per_item, strict=True))
        assert body["explanation"]["elasticities"][name] == pytest.approx(expected, rel=1e-12)


def test_the_alpha_elasticity_matches_finite_differences_of_the_accidents_per_trip(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    # d log(sum_j s_j h_j) / d log alpha by central differences of the service's own figure,
    # through the alpha override: a relative step of 1e-5 leaves a truncation error ~1e-10.
    body = quote(client, tenant)
    step = 1e-5
    alpha = vehicle["alpha"]

    def accidents(value: float) -> float:
        shifted = quote(client, tenant, overrides={"alpha": value})
        return float(shifted["accidents_per_trip"])

    difference = (
        math.log(accidents(alpha * math.exp(step))) - math.log(accidents(alpha * math.exp(-step)))
    ) / (2 * step)
    assert body["explanation"]["elasticities"]["alpha"] == pytest.approx(difference, rel=1e-6)


def test_alpha_halved_is_the_quote_with_alpha_overridden_to_half(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    body = quote(client, tenant)
    halved = quote(client, tenant, overrides={"alpha": vehicle["alpha"] / 2})
    assert body["explanation"]["gross_premium_alpha_halved"] == halved["gross_premium"]
    assert body["explanation"]["gross_premium_alpha_at_prior_median"] is None  # no prior


def test_a_dry_run_prices_and_explains_but_stores_nothing(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    request = {**QUOTE, "vehicle_id": "car-x", "traffic": TRAFFIC}
    dry = client.post(
        "/v1/quotes?dry_run=true",
        json=request,
        headers={**tenant.headers, "Idempotency-Key": "dry-1"},
    )
    assert dry.status_code == 200, dry.text
    preview = dry.json()
    assert "quote_id" not in preview
    assert "location" not in dry.headers
    assert client.get("/v1/vehicles/car-x/quotes", headers=tenant.headers).json()["items"] == []
    stored = quote(client, tenant)
    money = ("pure_premium", "risk_loading", "expense_loading", "gross_premium", "explanation")
    assert {name: preview[name] for name in money} == {name: stored[name] for name in money}
    # The key was not used by the dry run: a real quote may take it.
    real = client.post(
        "/v1/quotes", json=request, headers={**tenant.headers, "Idempotency-Key": "dry-1"}
    )
    assert real.status_code == 201


def test_a_bad_dry_run_flag_is_a_problem_naming_it(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    answer = client.post(
        "/v1/quotes?dry_run=perhaps",
        json={**QUOTE, "vehicle_id": "car-x"},
        headers=tenant.headers,
    )
    assert answer.status_code == 422
    assert answer.json()["errors"][0]["field"] == "query.dry_run"


def test_asking_for_the_posterior_without_a_prior_is_a_problem_naming_the_basis(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    answer = client.post(
        "/v1/quotes",
        json={**QUOTE, "vehicle_id": "car-x", "pricing": {"basis": "posterior_mean"}},
        headers=tenant.headers,
    )
    assert answer.status_code == 422
    assert answer.json()["errors"][0]["field"] == "pricing.basis"
    assert client.get("/v1/vehicles/car-x/quotes", headers=tenant.headers).json()["items"] == []


def test_a_quote_without_severity_or_calibration_is_a_problem_naming_severity(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    request = {key: value for key, value in QUOTE.items() if key != "severity"}
    answer = client.post(
        "/v1/quotes", json={**request, "vehicle_id": "car-x"}, headers=tenant.headers
    )
    assert answer.status_code == 422
    assert answer.json()["errors"][0]["field"] == "severity"
