"""Quotes on the posterior (docs/model.md, section 10): E[h0] under the vehicle's posterior, the
mixed Poisson's loadings, the seeded band, new vehicles, vehicles the data do not pin, overrides."""

from __future__ import annotations

import math
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.api import quotes as quote_route
from app.schemas.quotes import QuoteRequest
from app.services import quotes
from models import (
    BetaPrior,
    FleetPrior,
    PricingPosterior,
    StateSpace,
    TransitionCounts,
    compound_poisson_moments,
    price,
    product_median,
)
from tests.app.conftest import TenantKey
from tests.app.test_priors import MANUAL, fleet_counts, post_fleet
from tests.app.test_quotes import QUOTE

PRIOR = FleetPrior.of(
    {
        part: BetaPrior(MANUAL[part]["a"], MANUAL[part]["b"])
        for part in ("gamma", "theta", "p3", "p0")
    }
)
SPACE = StateSpace.from_config()


@pytest.fixture
def counts(client: TestClient, tenant: TenantKey) -> TransitionCounts:
    """One thin vehicle (three trips, state counts: p0 has no density model) under the
    tenant's active manual prior."""
    found = fleet_counts(1, seed=21)[0]
    post_fleet(client, tenant, [found])
    made = client.post("/v1/priors", json={**MANUAL, "activate": True}, headers=tenant.headers)
    assert made.status_code == 201, made.text
    return found


def quote(client: TestClient, tenant: TenantKey, **changes: Any) -> dict[str, Any]:
    answer = client.post(
        "/v1/quotes", json={**QUOTE, "vehicle_id": "v-0", **changes}, headers=tenant.headers
    )
    assert answer.status_code == 201, answer.text
    body: dict[str, Any] = answer.json()
    return body


def test_the_frequency_is_e_h0_under_the_posterior(
    client: TestClient, tenant: TenantKey, counts: TransitionCounts
) -> None:
    body = quote(client, tenant, exposure={"trips_per_year": 1000})
    expected = PricingPosterior(
        space=SPACE, posterior=PRIOR.posterior(counts), shares=[1.0]
    ).frequency()
    assert body["basis"] == "posterior_mean"
    assert body["prior_id"] is not None
    assert body["traffic_results"][0]["h0"] == pytest.approx(expected.mean, rel=1e-12)
    assert body["expected_claims_per_year"] == pytest.approx(1000 * expected.mean, rel=1e-12)
    assert body["credibility"]["h0_numerical_error"] < 0.01
    # Standard-deviation principle over the mixed Poisson: Var(S) adds Var(lambda) mu^2.
    mu, cv = QUOTE["severity"]["mean"], QUOTE["severity"]["cv"]
    variance = 1000 * expected.mean * mu**2 * (1 + cv**2) + 1000**2 * expected.variance * mu**2
    assert body["aggregate_loss_sd"] == pytest.approx(math.sqrt(variance), rel=1e-12)
    z = body["credibility"]
    data = PRIOR.posterior(counts).credibility
    assert (z["z_gamma"], z["z_theta"], z["z_p3"], z["z_p0"]) == pytest.approx(
        (data["gamma"], data["theta"], data["p3"], data["p0"]), rel=1e-15
    )


def test_the_band_brackets_its_median_and_the_same_request_gives_the_same_figures(
    client: TestClient, tenant: TenantKey, counts: TransitionCounts
) -> None:
    first, second = quote(client, tenant), quote(client, tenant)
    band = first["band"]
    claims = band["expected_claims_per_year"]
    assert claims["q05"] <= claims["q50"] <= claims["q95"]
    pure = [float(band["pure_premium"][q]) for q in ("q05", "q50", "q95")]
    assert pure == sorted(pure)
    assert band["draws"] == 4000
    assert band["rejected_draws"] == 0
    money = ("pure_premium", "risk_loading", "expense_loading", "gross_premium", "band")
    assert {name: first[name] for name in money} == {name: second[name] for name in money}
    assert first["quote_id"] != second["quote_id"]
    # Read back, a quote is as issued.
    stored = client.get(f"/v1/quotes/{first['quote_id']}", headers=tenant.headers).json()
    assert stored == first


def test_a_new_vehicle_is_priced_at_the_prior_and_nothing_is_created(
    client: TestClient, tenant: TenantKey, counts: TransitionCounts
) -> None:
    unknown = client.post(
        "/v1/quotes", json={**QUOTE, "vehicle_id": "brand-new"}, headers=tenant.headers
    )
    assert unknown.status_code == 404
    answer = client.post(
        "/v1/quotes",
        json={
            **QUOTE,
            "vehicle_id": "brand-new",
            "new_vehicle": True,
            "exposure": {"trips_per_year": 500},
        },
        headers=tenant.headers,
    )
    assert answer.status_code == 201, answer.text
    body = answer.json()
    expected = PricingPosterior(
        space=SPACE, posterior=PRIOR.posterior(TransitionCounts.zeros(SPACE)), shares=[1.0]
    ).frequency()
    assert body["profile_version"] is None
    assert body["accidents_per_trip"] == pytest.approx(expected.mean, rel=1e-12)
    assert body["credibility"]["z_gamma"] == 0.0
    assert body["credibility"]["h0_mle"] is None
    assert client.get("/v1/vehicles/brand-new/profile", headers=tenant.headers).status_code == 404
    stored = client.get(f"/v1/quotes/{body['quote_id']}", headers=tenant.headers)
    assert stored.json() == body
    # For a known vehicle the flag changes nothing.
    known = quote(client, tenant, new_vehicle=True)
    plain = quote(client, tenant)
    assert known["gross_premium"] == plain["gross_premium"]
    # A new vehicle has no MLE.
    refused = client.post(
        "/v1/quotes",
        json={**QUOTE, "vehicle_id": "brand-new", "new_vehicle": True, "pricing": {"basis": "mle"}},
        headers=tenant.headers,
    )
    assert refused.status_code == 422
    assert refused.json()["errors"][0]["field"] == "pricing.basis"


def test_without_a_prior_a_new_vehicle_is_a_problem_naming_the_flag(
    client: TestClient, tenant: TenantKey
) -> None:
    answer = client.post(
        "/v1/quotes",
        json={**QUOTE, "vehicle_id": "brand-new", "new_vehicle": True},
        headers=tenant.headers,
    )
    assert answer.status_code == 422
    assert answer.json()["errors"][0]["field"] == "new_vehicle"


def test_a_vehicle_the_data_do_not_pin_is_priced_at_its_posterior(
    client: TestClient, tenant: TenantKey
) -> None:
    # Only free driving: no deviation, so alpha and beta are not identifiable.
    matrix = [[0] * 11 for _ in range(11)]
    matrix[0][0], matrix[0][10] = 500, 5
    posted = client.post(
        "/v1/vehicles/calm/state-counts",
        json={"config": {}, "transition_counts": matrix, "n_trips": 5},
        headers=tenant.headers,
    )
    assert posted.status_code == 201, posted.text
    request = {**QUOTE, "vehicle_id": "calm"}
    assert client.post("/v1/quotes", json=request, headers=tenant.headers).status_code == 422
    client.post("/v1/priors", json={**MANUAL, "activate": True}, headers=tenant.headers)
    priced = client.post("/v1/quotes", json=request, headers=tenant.headers)
    assert priced.status_code == 201, priced.text
    assert priced.json()["basis"] == "posterior_mean"
    on_mle = client.post(
        "/v1/quotes", json={**request, "pricing": {"basis": "mle"}}, headers=tenant.headers
    )
    assert on_mle.status_code == 422


def test_an_alpha_override_keeps_betas_posterior_marginal(
    client: TestClient, tenant: TenantKey, counts: TransitionCounts
) -> None:
    body = quote(client, tenant, overrides={"alpha": 0.05})
    expected = PricingPosterior(
        space=SPACE, posterior=PRIOR.posterior(counts), shares=[1.0], alpha=0.05
    ).frequency()
    assert body["accidents_per_trip"] == pytest.approx(expected.mean, rel=1e-12)


def test_the_what_ifs_on_alpha(
    client: TestClient, tenant: TenantKey, counts: TransitionCounts
) -> None:
    exposure = {"trips_per_year": 1000}
    body = quote(client, tenant, exposure=exposure)
    explanation = body["explanation"]
    # The prior's median of alpha, fixed, beta's posterior marginal kept: the quote with
    # that override.
    median = product_median(PRIOR.gamma, PRIOR.theta)
    at_median = quote(client, tenant, exposure=exposure, overrides={"alpha": median})
    assert explanation["gross_premium_alpha_at_prior_median"] == at_median["gross_premium"]
    # Alpha halved wherever the posterior puts it (its spread kept), priced as docs/model.md,
    # sections 8 and 10 say.
    halved = PricingPosterior(
        space=SPACE, posterior=PRIOR.posterior(counts), shares=[1.0], alpha_scale=0.5
    ).frequency()
    severity, pricing = QUOTE["severity"], QUOTE["pricing"]
    moments = compound_poisson_moments(
        1000 * halved.mean,
        severity_mean=severity["mean"],
        severity_cv=severity["cv"],
        claims_variance=1000**2 * halved.variance,
    )
    expected = price(
        moments,
        principle=pricing["principle"],
        loading=pricing["loading"],
        expense_ratio=pricing["expense_ratio"],
        currency="EUR",
    )
    assert explanation["gross_premium_alpha_halved"] == str(expected.gross_premium)
    assert float(explanation["gross_premium_alpha_halved"]) < float(body["gross_premium"])


@pytest.mark.parametrize("path", ["/v1/quotes", "/v1/quotes?dry_run=true"])
def test_figures_over_the_loops_share_are_computed_in_a_thread_to_the_same_answer(
    client: TestClient,
    tenant: TenantKey,
    counts: TransitionCounts,
    monkeypatch: pytest.MonkeyPatch,
    path: str,
) -> None:
    """With no share of the event loop, every quote's posterior figures are computed in a
    thread first (`QuoteOffTheLoop.price`), then answered on the loop from the memo: the
    figures the model gives, and a refusal as a refusal."""
    monkeypatch.setattr(quote_route, "LOOP_SHARE_POINTS", 0)
    rounds: list[QuoteRequest] = []
    price = quotes.QuoteOffTheLoop.price

    def counted(heavy: quotes.QuoteOffTheLoop) -> None:
        rounds.append(heavy.request)
        price(heavy)

    monkeypatch.setattr(quotes.QuoteOffTheLoop, "price", counted)
    exposure = {"trips_per_year": 1234}
    body = {**QUOTE, "vehicle_id": "v-0", "exposure": exposure, "overrides": {"alpha": 0.0123}}
    answer = client.post(path, json=body, headers=tenant.headers)
    assert answer.status_code in (200, 201), answer.text
    assert [request.vehicle_id for request in rounds] == ["v-0"]
    expected = PricingPosterior(
        space=SPACE, posterior=PRIOR.posterior(counts), shares=[1.0], alpha=0.0123
    ).frequency()
    assert answer.json()["accidents_per_trip"] == pytest.approx(expected.mean, rel=1e-12)
    # No point of this posterior has alpha + beta <= 1 with beta at 0.99 and alpha at 0.5.
    refused_body = {**body, "overrides": {"alpha": 0.5, "beta": 0.99}}
    refused = client.post(path, json=refused_body, headers=tenant.headers)
    assert refused.status_code == 422, refused.text
