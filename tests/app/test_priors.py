"""Fleet priors: made from the fleet or by hand, versioned, one active; profiles under it."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from models import (
    PARTS,
    BetaPrior,
    FleetPrior,
    PartCounts,
    PricingPosterior,
    RiskChain,
    StateSpace,
    TransitionCounts,
    fit_fleet_prior,
    fit_per_state_strength,
    fleet_balance,
    fleet_correlation,
    fleet_dispersion,
    simulate_trips,
    trip_trials,
)
from tests.app.conftest import TenantKey
from tests.app.trips import recorded_history, simulated_trips

MANUAL: dict[str, Any] = {
    "source": "manual",
    "gamma": {"a": 3.0, "b": 7.0},
    "theta": {"a": 2.0, "b": 4.0},
    "p3": {"a": 2.0, "b": 198.0},
    "p0": {"a": 90.0, "b": 10.0},
}


def fleet_counts(n_vehicles: int, *, seed: int) -> list[TransitionCounts]:
    """Vehicles of one fleet whose alpha and beta differ, a few trips each."""
    space = StateSpace.from_config()
    rng = np.random.default_rng(seed)
    fleet = []
    for index in range(n_vehicles):
        gamma, theta = rng.beta(6, 14), rng.beta(4, 6)
        chain = RiskChain.from_parameters(
            space, alpha=gamma * theta, beta=gamma * (1 - theta), p0=0.9, p3=0.02
        )
        fleet.append(simulate_trips(chain, 3, seed=seed * 1000 + index).counts())
    return fleet


def post_fleet(client: TestClient, tenant: TenantKey, fleet: list[TransitionCounts]) -> None:
    for index, counts in enumerate(fleet):
        answer = client.post(
            f"/v1/vehicles/v-{index}/state-counts",
            json={"config": {}, "transition_counts": counts.matrix.tolist(), "n_trips": 3},
            headers=tenant.headers,
        )
        assert answer.status_code == 201, answer.text


def test_a_fleet_prior_is_the_empirical_bayes_fit_of_the_tenants_vehicles(
    client: TestClient, tenant: TenantKey, other_tenant: TenantKey
) -> None:
    fleet = fleet_counts(24, seed=7)
    post_fleet(client, tenant, fleet)
    post_fleet(client, other_tenant, fleet_counts(3, seed=8))  # not the tenant's fleet
    made = client.post("/v1/priors", json={"source": "fleet"}, headers=tenant.headers)
    assert made.status_code == 201, made.text
    body = made.json()
    assert made.headers["location"] == f"/v1/priors/{body['prior_id']}"
    expected = fit_fleet_prior(fleet)
    for part in ("gamma", "theta", "p3", "p0"):
        # The same counts through the same fit: only JSON's round trip of floats between.
        assert body[part]["a"] == pytest.approx(expected.prior.part(part).a, rel=1e-12)
        assert body[part]["b"] == pytest.approx(expected.prior.part(part).b, rel=1e-12)
        assert body["n_vehicles"][part] == expected.fits[part].n_units
        assert body["capped"][part] == expected.fits[part].capped
    strength = fit_per_state_strength(fleet)
    assert body["per_state"]["gamma"] == pytest.approx(strength.gamma.concentration, rel=1e-12)
    assert body["per_state"]["theta"] == pytest.approx(strength.theta.concentration, rel=1e-12)
    assert body["per_state_fit"] == {
        "gamma_units": strength.gamma.n_units,
        "theta_units": strength.theta.n_units,
        "gamma_capped": strength.gamma.capped,
        "theta_capped": strength.theta.capped,
    }
    assert body["version"] == 1
    assert body["active"] is False
    assert body["source"] == "fleet"
    assert client.get("/v1/priors/active", headers=tenant.headers).status_code == 404


def driven_fleet(thick: int, thin: int, *, seed: int) -> list[tuple[TransitionCounts, int]]:
    """`thick` vehicles of 20 to 30 trips and `thin` of 2, alpha and beta spread as in
    `fleet_counts`, each with its trips."""
    space = StateSpace.from_config()
    rng = np.random.default_rng(seed)
    fleet = []
    for index in range(thick + thin):
        trips = int(rng.integers(20, 31)) if index < thick else 2
        gamma, theta = rng.beta(6, 14), rng.beta(4, 6)
        chain = RiskChain.from_parameters(
            space, alpha=gamma * theta, beta=gamma * (1 - theta), p0=0.9, p3=0.02
        )
        fleet.append((simulate_trips(chain, trips, seed=seed * 1000 + index).counts(), trips))
    return fleet


def post_driven_fleet(
    client: TestClient, tenant: TenantKey, fleet: list[tuple[TransitionCounts, int]]
) -> None:
    for index, (counts, trips) in enumerate(fleet):
        answer = client.post(
            f"/v1/vehicles/d-{index}/state-counts",
            json={"config": {}, "transition_counts": counts.matrix.tolist(), "n_trips": trips},
            headers=tenant.headers,
        )
        assert answer.status_code == 201, answer.text


def test_a_fleet_prior_reports_its_balance_on_the_vehicles_of_twenty_trips_or_more(
    client: TestClient, tenant: TenantKey
) -> None:
    """The balance is the model's (`models.fleet_balance`) over the same counts: the prior's
    E[h0] for a new vehicle against the long-run mean of the 30 vehicles of 20+ trips (the
    thin ones are not measured on)."""
    fleet = driven_fleet(30, 8, seed=4)
    post_driven_fleet(client, tenant, fleet)
    made = client.post("/v1/priors", json={"source": "fleet"}, headers=tenant.headers)
    assert made.status_code == 201, made.text
    balance = made.json()["balance"]
    counts = [stored for stored, _ in fleet]
    expected = fleet_balance(fit_fleet_prior(counts).prior, StateSpace.from_config(), counts)
    assert expected is not None
    assert balance["vehicles"] == 30
    assert balance["min_trips"] == 20
    assert balance["predictive_mean_h0"] == pytest.approx(expected.predictive_mean, rel=1e-9)
    assert balance["fleet_mean_h0"] == pytest.approx(expected.fleet.mean, rel=1e-9)
    assert balance["fleet_mean_low"] < balance["fleet_mean_h0"] < balance["fleet_mean_high"]
    assert balance["ratio"] == pytest.approx(expected.ratio, rel=1e-9)
    assert balance["ratio_low"] < balance["ratio"] < balance["ratio_high"]
    prior_id = made.json()["prior_id"]
    assert client.get(f"/v1/priors/{prior_id}", headers=tenant.headers).json()["balance"] == (
        balance
    )
    assert made.json()["between_trips"] is None  # state counts: no trips recorded


def test_a_fleet_prior_reports_the_between_trip_dispersion_of_its_vehicles_trips(
    client: TestClient, tenant: TenantKey
) -> None:
    """Pooled over the vehicles' recorded trips (each about its own rate), as the model pools
    the same trips' moments; trips of the paper's chain, so the test does not reject."""
    moments = []
    for index in range(20):
        bodies = simulated_trips(3, seed=300 + index, alpha=0.05 + 0.004 * index)
        matrices = []
        for body in bodies:
            answer = client.post(f"/v1/vehicles/t-{index}/trips", json=body, headers=tenant.headers)
            assert answer.status_code == 201, answer.text
            matrices.append(answer.json()["trip"]["transition_counts"])
        moments.append(recorded_history(matrices)[0].moments)
    made = client.post("/v1/priors", json={"source": "fleet"}, headers=tenant.headers)
    assert made.status_code == 201, made.text
    between = made.json()["between_trips"]
    for name in ("gamma", "theta", "p0"):
        expected = fleet_dispersion([vehicle[PARTS.index(name)] for vehicle in moments])
        assert expected is not None
        # A vehicle whose trips say nothing of a part (its trials all in one trip) is left out.
        assert between[name]["vehicles"] == expected.vehicles >= 15
        assert between[name]["statistic"] == pytest.approx(expected.statistic, rel=1e-9)
        assert between[name]["rho"] == pytest.approx(expected.rho, rel=1e-9, abs=1e-15)
        assert between[name]["p_value"] > 0.01, (name, between[name])


def test_a_fleet_with_too_few_driven_vehicles_and_a_manual_prior_have_no_balance(
    client: TestClient, tenant: TenantKey
) -> None:
    post_driven_fleet(client, tenant, driven_fleet(29, 8, seed=5))
    made = client.post("/v1/priors", json={"source": "fleet"}, headers=tenant.headers)
    assert made.status_code == 201, made.text
    assert made.json()["balance"] is None
    manual = client.post("/v1/priors", json=MANUAL, headers=tenant.headers)
    assert manual.status_code == 201, manual.text
    assert manual.json()["balance"] is None


def test_a_manual_prior_may_give_per_state_strengths_and_a_fleet_prior_may_not(
    client: TestClient, tenant: TenantKey
) -> None:
    plain = client.post("/v1/priors", json=MANUAL, headers=tenant.headers).json()
    assert plain["per_state"] is None
    refused = client.post(
        "/v1/priors",
        json={**MANUAL, "per_state": {"gamma": 0.0, "theta": 5.0}},
        headers=tenant.headers,
    )
    assert refused.status_code == 422
    assert refused.json()["errors"][0]["field"] == "per_state.gamma"
    fleet = client.post(
        "/v1/priors",
        json={"source": "fleet", "per_state": {"gamma": 5.0, "theta": 5.0}},
        headers=tenant.headers,
    )
    assert fleet.status_code == 422
    assert "per_state" in fleet.json()["detail"]


def test_a_fleet_too_small_is_refused_by_part_and_nothing_is_stored(
    client: TestClient, tenant: TenantKey
) -> None:
    post_fleet(client, tenant, fleet_counts(5, seed=9))
    refused = client.post("/v1/priors", json={"source": "fleet"}, headers=tenant.headers)
    assert refused.status_code == 422
    problem = refused.json()
    assert problem["errors"][0]["field"] == "source"
    assert "gamma" in problem["detail"]
    assert client.get("/v1/priors", headers=tenant.headers).json()["items"] == []


@pytest.mark.parametrize(
    ("part", "field", "value"),
    [
        ("gamma", "a", 0.0),
        ("theta", "b", -1.0),
        ("p3", "a", "NaN"),
        ("p0", "b", None),
        # Accepted once: beta_jacobi then divided by zero at every quote and profile read.
        ("gamma", "a", 1e-300),
        ("theta", "b", 0.0999),
        ("p3", "a", 1.01e6),
    ],
)
def test_a_manual_prior_with_bad_parameters_names_the_field_and_stores_nothing(
    client: TestClient, tenant: TenantKey, part: str, field: str, value: Any
) -> None:
    body = {**MANUAL, part: {**MANUAL[part], field: value}}
    refused = client.post("/v1/priors", json=body, headers=tenant.headers)
    assert refused.status_code == 422, refused.text
    assert refused.headers["content-type"] == "application/problem+json"
    assert refused.json()["errors"][0]["field"] == f"{part}.{field}"
    assert client.get("/v1/priors", headers=tenant.headers).json()["items"] == []


def test_priors_are_versioned_and_one_at_most_is_active(
    client: TestClient, tenant: TenantKey, other_tenant: TenantKey
) -> None:
    first = client.post("/v1/priors", json={**MANUAL, "activate": True}, headers=tenant.headers)
    second = client.post("/v1/priors", json=MANUAL, headers=tenant.headers)
    assert (first.json()["version"], second.json()["version"]) == (1, 2)
    first_id, second_id = first.json()["prior_id"], second.json()["prior_id"]
    assert client.get("/v1/priors/active", headers=tenant.headers).json()["prior_id"] == first_id

    activated = client.post(f"/v1/priors/{second_id}/activate", headers=tenant.headers)
    assert activated.status_code == 200
    assert activated.json()["active"] is True
    listed = client.get("/v1/priors", headers=tenant.headers).json()["items"]
    assert [(p["prior_id"], p["active"]) for p in listed] == [
        (second_id, True),
        (first_id, False),
    ]
    assert client.get(f"/v1/priors/{first_id}", headers=tenant.headers).json()["active"] is False

    # Another tenant sees none of them.
    assert client.get(f"/v1/priors/{first_id}", headers=other_tenant.headers).status_code == 404
    assert client.get("/v1/priors", headers=other_tenant.headers).json()["items"] == []

    assert client.post("/v1/priors/active/deactivate", headers=tenant.headers).status_code == 204
    assert client.get("/v1/priors/active", headers=tenant.headers).status_code == 404
    listed = client.get("/v1/priors", headers=tenant.headers).json()["items"]
    assert [p["active"] for p in listed] == [False, False]


def test_priors_page_by_version(client: TestClient, tenant: TenantKey) -> None:
    for _ in range(3):
        client.post("/v1/priors", json=MANUAL, headers=tenant.headers)
    page = client.get("/v1/priors?limit=2", headers=tenant.headers).json()
    assert [p["version"] for p in page["items"]] == [3, 2]
    rest = client.get(f"/v1/priors?cursor={page['next_cursor']}", headers=tenant.headers).json()
    assert [p["version"] for p in rest["items"]] == [1]
    assert rest["next_cursor"] is None


def test_a_retried_prior_with_its_key_is_made_once(client: TestClient, tenant: TenantKey) -> None:
    headers = {**tenant.headers, "Idempotency-Key": "prior-1"}
    first = client.post("/v1/priors", json=MANUAL, headers=headers)
    again = client.post("/v1/priors", json=MANUAL, headers=headers)
    assert first.status_code == again.status_code == 201
    assert again.json() == first.json()
    assert len(client.get("/v1/priors", headers=tenant.headers).json()["items"]) == 1


def test_unknown_and_malformed_prior_ids(client: TestClient, tenant: TenantKey) -> None:
    unknown = "pr_" + "0" * 32
    assert client.get(f"/v1/priors/{unknown}", headers=tenant.headers).status_code == 404
    assert client.post(f"/v1/priors/{unknown}/activate", headers=tenant.headers).status_code == 404
    malformed = client.get("/v1/priors/pr_nothex", headers=tenant.headers)
    assert malformed.status_code == 422
    assert malformed.json()["errors"][0]["field"] == "path.prior_id"


def test_a_profile_read_under_the_active_prior_shows_each_parts_credibility(
    client: TestClient, tenant: TenantKey
) -> None:
    counts = fleet_counts(1, seed=11)[0]
    post_fleet(client, tenant, [counts])
    assert (
        client.get("/v1/vehicles/v-0/profile", headers=tenant.headers).json()["credibility"] is None
    )
    prior_id = client.post(
        "/v1/priors", json={**MANUAL, "activate": True}, headers=tenant.headers
    ).json()["prior_id"]
    profile = client.get("/v1/vehicles/v-0/profile", headers=tenant.headers).json()
    block = profile["credibility"]
    assert block["prior_id"] == prior_id
    data = PartCounts.of(counts)
    prior = FleetPrior.of(
        {
            part: BetaPrior(MANUAL[part]["a"], MANUAL[part]["b"])
            for part in MANUAL
            if part != "source"
        }
    )
    for part in ("gamma", "theta", "p3", "p0"):
        k, n = data.part(part)
        a, b = MANUAL[part]["a"], MANUAL[part]["b"]
        # The conjugate update and Buhlmann's Z, by hand.
        assert (block[part]["successes"], block[part]["trials"]) == (k, n)
        assert block[part]["posterior"] == {"a": a + k, "b": b + n - k}
        assert block[part]["z"] == pytest.approx(n / (n + a + b), rel=1e-15)
    # E[h0] at the reference density over the whole posterior (gamma, theta, p3 and p0: the
    # vehicle's p0 has no density model), as models.posterior integrates it.
    expected = PricingPosterior(
        space=StateSpace.from_config(), posterior=prior.posterior(counts), shares=[1.0]
    ).frequency()
    assert block["h0_posterior_mean"] == pytest.approx(expected.mean, rel=1e-12)
    assert block["h0_numerical_error"] < 0.01
    assert block["h0_mle"] == profile["h0"]
    # The stored profile is unchanged: the block is computed when read.
    history = client.get("/v1/vehicles/v-0/profiles", headers=tenant.headers).json()["items"]
    assert history[0]["credibility"] == block
    assert history[0]["version"] == 1


def test_a_cursor_past_int32_pages_every_list(client: TestClient, tenant: TenantKey) -> None:
    # PostgreSQL refuses to compare an INTEGER column with a bound past int32 unless the bound
    # is a BIGINT: found by the parameter fuzzer on the priors list, true of every list.
    post_fleet(client, tenant, fleet_counts(1, seed=12))
    client.post("/v1/priors", json=MANUAL, headers=tenant.headers)
    cursor = str(3 * 10**9)
    for path in ("/v1/priors", "/v1/vehicles/v-0/profiles", "/v1/vehicles/v-0/quotes"):
        answer = client.get(f"{path}?cursor={cursor}", headers=tenant.headers)
        assert answer.status_code == 200, (path, answer.text)
    assert (
        len(client.get(f"/v1/priors?cursor={cursor}", headers=tenant.headers).json()["items"]) == 1
    )


def test_a_fleet_whose_trips_vary_prices_with_its_between_trip_correlation(
    client: TestClient, tenant: TenantKey
) -> None:
    """Each trip's alpha drawn about its driver's: the pooled test rejects, the prior stores
    the model's rho (`models.fleet_correlation` of the same trips), fits on trials discounted
    by it, and a profile's posterior and Z use the vehicle's own trip sizes; a state-counts
    vehicle's trials are discounted at the fleet's trials per trip, and it says so."""
    rng = np.random.default_rng(21)
    moments, fleet, recorded = [], [], []
    for index in range(24):
        alpha = 0.07 * np.exp(0.5 * rng.standard_normal(4))
        matrices = []
        for trip, trip_alpha in enumerate(alpha):
            (body,) = simulated_trips(1, seed=7000 + 10 * index + trip, alpha=float(trip_alpha))
            body["trip_id"] = f"trip-{trip}"
            answer = client.post(f"/v1/vehicles/h-{index}/trips", json=body, headers=tenant.headers)
            assert answer.status_code == 201, answer.text
            matrices.append(answer.json()["trip"]["transition_counts"])
        history = recorded_history(matrices)[0]
        moments.append(history.moments)
        recorded.append(trip_trials(history.moments))
        fleet.append(
            TransitionCounts.total(
                [
                    TransitionCounts.from_matrix(StateSpace.from_config(), m, n_trips=1)
                    for m in matrices
                ]
            )
        )
    correlation = fleet_correlation(moments)
    assert "theta" in correlation
    made = client.post(
        "/v1/priors", json={"source": "fleet", "activate": True}, headers=tenant.headers
    )
    assert made.status_code == 201, made.text
    stored = made.json()["trip_correlation"]
    for name in ("gamma", "theta", "p0"):
        if name in correlation:
            assert stored[name]["rho"] == pytest.approx(correlation[name].rho, rel=1e-12)
            assert stored[name]["trials_per_trip"] == pytest.approx(
                correlation[name].trials_per_trip, rel=1e-12
            )
        else:
            assert stored[name] is None
    expected = fit_fleet_prior(fleet, correlation=correlation, recorded=recorded).prior
    assert made.json()["theta"]["a"] == pytest.approx(expected.theta.a, rel=1e-9)
    block = client.get("/v1/vehicles/h-0/profile", headers=tenant.headers).json()["credibility"]
    posterior = expected.posterior(fleet[0], recorded[0])
    theta = block["theta"]
    assert theta["trials_without_trips"] == 0
    assert theta["effective_trials"] == pytest.approx(posterior.effective_trials["theta"])
    assert theta["effective_trials"] < theta["trials"]
    assert theta["z"] == pytest.approx(posterior.credibility["theta"], rel=1e-12)
    assert theta["posterior"]["a"] == pytest.approx(posterior.theta.a, rel=1e-12)
    # The same counts posted as state counts have no trips of their own.
    answer = client.post(
        "/v1/vehicles/c-0/state-counts",
        json={"config": {}, "transition_counts": fleet[0].matrix.tolist(), "n_trips": 4},
        headers=tenant.headers,
    )
    assert answer.status_code == 201, answer.text
    counted = client.get("/v1/vehicles/c-0/profile", headers=tenant.headers).json()
    assert counted["trip_trials"] is None
    theta = counted["credibility"]["theta"]
    assert theta["trials_without_trips"] == theta["trials"]
    assert theta["effective_trials"] == pytest.approx(
        correlation["theta"].effective_trials(theta["trials"])
    )
