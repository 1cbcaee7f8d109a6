"""GET /v1/portfolio: the tenant's book, from each vehicle's latest stored quote, computed by the
database; hand-computed figures on rows written directly, and the service's own quotes."""

from __future__ import annotations

import secrets
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.db import repositories
from app.db.base import utc_now
from app.db.tables import Quote, Tenant, Vehicle
from app.services.listing_columns import quote_columns
from app.services.portfolio import QUANTILES, interpolated, quantile_ranks
from tests.app.conftest import Sessions, TenantKey
from tests.app.test_priors import MANUAL, fleet_counts, post_fleet
from tests.app.test_quotes import QUOTE

EMPTY_DISTRIBUTIONS = {"trips": None, "hours": None}


def portfolio(client: TestClient, tenant: TenantKey) -> dict[str, Any]:
    answer = client.get("/v1/portfolio", headers=tenant.headers)
    assert answer.status_code == 200, answer.text
    body: dict[str, Any] = answer.json()
    return body


def test_an_empty_book_is_zeros_and_nulls(client: TestClient, tenant: TenantKey) -> None:
    assert portfolio(client, tenant) == {
        "vehicles": 0,
        "vehicles_with_profile": 0,
        "vehicles_quoted": 0,
        "exposure_basis": None,
        "frequency": EMPTY_DISTRIBUTIONS,
        "priced_on": {
            "posterior_mean": 0,
            "mle": 0,
            "posterior_mean_share": None,
            "mle_share": None,
        },
        "new_vehicle_quotes": 0,
        "prior": None,
        "calibration": None,
    }


def test_without_a_key_it_is_a_problem(client: TestClient) -> None:
    answer = client.get("/v1/portfolio")
    assert answer.status_code == 401
    assert answer.headers["content-type"].startswith("application/problem+json")


def test_quantiles_are_numpys_linear_definition() -> None:
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 5, 20, 101):
        values = np.sort(rng.lognormal(-6, 1.5, size=n))
        for p in QUANTILES.values():
            low, high, weight = quantile_ranks(n, p)
            found = interpolated(values[low - 1], values[high - 1], weight)
            assert found == np.quantile(values, p)


def _tenant_id(sessions: Sessions, tenant: TenantKey) -> int:
    read, _ = sessions
    with read() as session:
        found = session.scalar(select(Tenant.id).where(Tenant.name == tenant.name))
    assert found is not None
    return found


def test_the_figures_are_those_of_each_vehicles_latest_quote(
    client: TestClient, tenant: TenantKey, sessions: Sessions
) -> None:
    """Quote rows written directly with chosen columns: per vehicle its latest quote counts,
    per exposure basis, and the figures are the hand-computed ones."""
    post_fleet(client, tenant, fleet_counts(8, seed=11))  # v-0 .. v-7, each with a profile
    tenant_id = _tenant_id(sessions, tenant)
    _, write = sessions
    with write.begin() as session:
        session.add(
            Vehicle(
                tenant_id=tenant_id,
                vehicle_id="no-profile",
                state_space={},
                counts={},
                profile_version=0,
            )
        )
        session.flush()
        found = session.execute(
            select(Vehicle.vehicle_id, Vehicle.id).where(Vehicle.tenant_id == tenant_id)
        )
        pks: dict[str, int] = {str(row[0]): int(row[1]) for row in found}
        rows = []

        def quote(vehicle: str | None, basis: str, frequency: float | None, pricing: str) -> None:
            rows.append(
                {
                    "quote_id": f"q_{secrets.token_hex(16)}",
                    "tenant_id": tenant_id,
                    "vehicle_pk": None if vehicle is None else pks[vehicle],
                    "profile_version": None if vehicle is None else 1,
                    "model_version": "1.1.0",
                    "created_at": utc_now(),
                    "body": {},
                    "basis": basis,
                    "frequency": frequency,
                    "pricing_basis": pricing,
                    "run_id": None,
                }
            )

        # Earlier quotes, superseded by each vehicle's latest below.
        quote("v-0", "hours", 0.9, "mle")
        quote("v-1", "trips", 0.7, "mle")
        quote("v-5", "trips", 0.0001, "posterior_mean")
        # The latest: five per trip (0.001 .. 0.005, in no order), one per hour, one of
        # exposure 0 (no frequency), and a new vehicle's (no vehicle: counted apart).
        for vehicle, frequency in (("v-0", 0.004), ("v-1", 0.001), ("v-2", 0.003)):
            quote(vehicle, "trips", frequency, "posterior_mean")
        quote("v-3", "trips", 0.002, "mle")
        quote("v-4", "trips", 0.005, "mle")
        quote("v-5", "hours", 0.01, "mle")
        quote("v-6", "trips", None, "mle")
        quote(None, "trips", 0.5, "posterior_mean")
        repositories.insert_quotes(session, rows)
    body = portfolio(client, tenant)
    # n = 5 sorted 1..5 (e-3): the p quantile is at rank 1 + 4p, interpolated.
    trips = {"q05": 1.2e-3, "q25": 2e-3, "q50": 3e-3, "q75": 4e-3, "q95": 4.8e-3}
    assert body["frequency"]["trips"] == {
        "vehicles": 6,
        "vehicles_with_frequency": 5,
        "mean": pytest.approx(3e-3, rel=1e-12),
        **{name: pytest.approx(value, rel=1e-12) for name, value in trips.items()},
    }
    assert body["frequency"]["hours"] == {
        "vehicles": 1,
        "vehicles_with_frequency": 1,
        "mean": 0.01,
        **dict.fromkeys(QUANTILES, 0.01),
    }
    assert (body["vehicles"], body["vehicles_with_profile"], body["vehicles_quoted"]) == (9, 8, 7)
    assert body["exposure_basis"] == "mixed"
    assert body["priced_on"] == {
        "posterior_mean": 3,
        "mle": 4,
        "posterior_mean_share": pytest.approx(3 / 7),
        "mle_share": pytest.approx(4 / 7),
    }
    assert body["new_vehicle_quotes"] == 1


def test_the_portfolio_of_issued_quotes_and_what_the_tenant_prices_with(
    client: TestClient, tenant: TenantKey, other_tenant: TenantKey, sessions: Sessions
) -> None:
    """Quotes the service issued: their rows' columns are the bodies' figures, the portfolio's
    are numpy's over the latest ones, and the active prior's and calibration's balances are
    theirs as they report them."""
    post_fleet(client, tenant, fleet_counts(6, seed=12))
    post_fleet(client, other_tenant, fleet_counts(2, seed=13))  # another's book
    prior = client.post("/v1/priors", json={**MANUAL, "activate": True}, headers=tenant.headers)
    assert prior.status_code == 201, prior.text
    issued: dict[str, dict[str, Any]] = {}
    for index in range(6):
        for trips in (500.0, 1000.0 + 100 * index):
            answer = client.post(
                "/v1/quotes",
                json={**QUOTE, "vehicle_id": f"v-{index}", "exposure": {"trips_per_year": trips}},
                headers=tenant.headers,
            )
            assert answer.status_code == 201, answer.text
            issued[f"v-{index}"] = answer.json()
    other = client.post(
        "/v1/quotes", json={**QUOTE, "vehicle_id": "v-0"}, headers=other_tenant.headers
    )
    assert other.status_code == 201, other.text
    read, _ = sessions
    ids = [body["quote_id"] for body in issued.values()]
    with read() as session:
        stored = session.execute(
            select(Quote.quote_id, Quote.basis, Quote.frequency, Quote.pricing_basis).where(
                Quote.quote_id.in_(ids)
            )
        ).all()
        vehicles = session.execute(
            select(Vehicle.vehicle_id, Vehicle.latest_h0, Vehicle.latest_n_trips).where(
                Vehicle.vehicle_id.in_(list(issued)),
                Vehicle.tenant_id == _tenant_id(sessions, tenant),
            )
        ).all()
    by_id = {body["quote_id"]: body for body in issued.values()}
    for quote_id, basis, frequency, pricing in stored:
        assert {"basis": basis, "frequency": frequency, "pricing_basis": pricing} == quote_columns(
            by_id[quote_id]
        )
        assert basis == "trips"
        assert pricing == "posterior_mean"
    for vehicle_id, h0, n_trips in vehicles:
        profile = client.get(f"/v1/vehicles/{vehicle_id}/profile", headers=tenant.headers).json()
        assert (h0, n_trips) == (profile["h0"], profile["n_trips"])
    frequencies = np.array(
        [
            body["expected_claims_per_year"] / body["exposure"]["trips_per_year"]
            for body in issued.values()
        ]
    )
    body = portfolio(client, tenant)
    trips = body["frequency"]["trips"]
    assert trips["vehicles"] == trips["vehicles_with_frequency"] == 6
    assert trips["mean"] == pytest.approx(float(np.mean(frequencies)), rel=1e-12)
    for name, p in QUANTILES.items():
        assert trips[name] == float(np.quantile(frequencies, p))
    assert body["frequency"]["hours"] is None
    assert body["exposure_basis"] == "trips"
    assert body["priced_on"]["posterior_mean_share"] == 1.0
    active = client.get("/v1/priors/active", headers=tenant.headers).json()
    assert body["prior"] == {
        "prior_id": active["prior_id"],
        "version": active["version"],
        "balance": active["balance"],
    }
    assert body["calibration"] is None
