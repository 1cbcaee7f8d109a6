"""Quotes of a tenant that prices with the per_state family (docs/model.md, section 14): the rows'
own MLEs without a prior, shrunk with the prior's strengths, against a dense solve written here."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from models import (
    PARTS,
    BetaPrior,
    FleetPrior,
    PerStateStrength,
    PricingPosterior,
    RiskChain,
    RowShrinkage,
    StateSpace,
    StrengthFit,
    TransitionCounts,
    simulate_trips,
)
from tests.app.conftest import TenantKey
from tests.app.test_priors import MANUAL
from tests.app.test_quotes import QUOTE

SPACE = StateSpace.from_config()
D, C = SPACE.n_intervals, SPACE.conflict_state
STRENGTH = {"gamma": 40.0, "theta": 15.0}


def row_roles(matrix: np.ndarray[Any, Any], i: int) -> tuple[int, int, int, int]:
    """(A_i, B_i, M_i, N_i) of row i by hand: down, stay and up by direction."""
    down = int(matrix[i, :i].sum())
    stay = int(matrix[i, i])
    up = int(matrix[i, i + 1 : D + 2].sum())
    if i < C:
        return down, stay, 0, up
    if i == C:
        return 0, 0, down + up, stay
    return up, stay, 0, down


def dense_h0(alpha: list[float], beta: list[float], p0: float, p3: float) -> float:
    """h(0) of the per-row chain by a dense solve of (I - Q) h = r."""
    n = D + 3
    matrix = np.zeros((n, n))
    matrix[0, 0], matrix[0, 1], matrix[0, n - 1] = (1 - p3) * p0, (1 - p3) * (1 - p0), p3
    for i in range(1, D + 1):
        a, b = alpha[i - 1], beta[i - 1]
        g = a + b
        if i < C:
            matrix[i, i - 1], matrix[i, i], matrix[i, i + 1] = a, b, 1 - g
        elif i == C:
            matrix[i, i - 1], matrix[i, i], matrix[i, i + 1] = g / 2, 1 - g, g / 2
        else:
            matrix[i, i - 1], matrix[i, i], matrix[i, i + 1] = 1 - g, b, a
    q = matrix[: D + 1, : D + 1]
    r = matrix[: D + 1, D + 1]
    return float(np.linalg.solve(np.eye(D + 1) - q, r)[0])


@pytest.fixture
def counts(client: TestClient, tenant: TenantKey) -> TransitionCounts:
    chain = RiskChain.from_parameters(SPACE, alpha=0.25, beta=0.3, p0=0.85, p3=0.02)
    found = simulate_trips(chain, 100, seed=17).counts()
    answer = client.post(
        "/v1/vehicles/rows/state-counts",
        json={"config": {}, "transition_counts": found.matrix.tolist(), "n_trips": 100},
        headers=tenant.headers,
    )
    assert answer.status_code == 201, answer.text
    return found


def per_state(client: TestClient, tenant: TenantKey) -> None:
    answer = client.patch("/v1/tenant", json={"model_family": "per_state"}, headers=tenant.headers)
    assert answer.status_code == 200, answer.text


def quote(client: TestClient, tenant: TenantKey, **changes: Any) -> Any:
    return client.post(
        "/v1/quotes",
        json={**QUOTE, "vehicle_id": "rows", "exposure": {"trips_per_year": 1000}, **changes},
        headers=tenant.headers,
    )


def row0(matrix: np.ndarray[Any, Any]) -> tuple[float, float]:
    stays, moves = int(matrix[0, 0]), int(matrix[0, 1 : D + 2].sum())
    p3 = int(matrix[0, D + 2]) / int(matrix[0].sum())
    return stays / (stays + moves), p3


def test_without_a_prior_each_row_is_priced_at_its_own_mle(
    client: TestClient, tenant: TenantKey, counts: TransitionCounts
) -> None:
    paper = quote(client, tenant).json()
    per_state(client, tenant)
    answer = quote(client, tenant)
    assert answer.status_code == 201, answer.text
    body = answer.json()
    matrix = counts.matrix
    roles = [row_roles(matrix, i) for i in range(1, D + 1)]
    errors = sum(r[0] for r in roles)
    shared_theta = errors / (errors + sum(r[1] for r in roles))
    alpha, beta = [], []
    for i, (a, b, m, n) in enumerate(roles, start=1):
        gamma = (a + b + m) / (a + b + m + n)
        theta = shared_theta if i == C else a / (a + b)
        alpha.append(gamma * theta)
        beta.append(gamma * (1 - theta))
    p0, p3 = row0(matrix)
    h0 = dense_h0(alpha, beta, p0, p3)
    assert body["model_family"] == "per_state"
    assert body["row_parameters"]["shrunk"] is False
    assert body["row_parameters"]["alpha"] == pytest.approx(alpha, rel=1e-12)
    assert body["traffic_results"][0]["h0"] == pytest.approx(h0, rel=1e-9)
    assert body["expected_claims_per_year"] == pytest.approx(1000 * h0, rel=1e-9)
    assert body["band"] is None
    assert body["credibility"] is None
    assert body["explanation"]["elasticities"]["alpha"] is None
    halved = body["explanation"]["gross_premium_alpha_halved"]
    assert float(halved) < float(body["gross_premium"])
    # The paper family's quote of the same vehicle, before the switch, is another number
    # and comes back exactly when the tenant switches back.
    assert paper["model_family"] == "paper"
    assert paper["traffic_results"][0]["h0"] != pytest.approx(h0, rel=1e-6)
    client.patch("/v1/tenant", json={"model_family": "paper"}, headers=tenant.headers)
    again = quote(client, tenant).json()
    assert again["gross_premium"] == paper["gross_premium"]
    assert again["model_family"] == "paper"


def test_with_the_priors_strengths_each_row_is_its_conjugate_update(
    client: TestClient, tenant: TenantKey, counts: TransitionCounts
) -> None:
    made = client.post(
        "/v1/priors",
        json={**MANUAL, "per_state": STRENGTH, "activate": True},
        headers=tenant.headers,
    )
    assert made.status_code == 201, made.text
    assert made.json()["per_state"] == STRENGTH
    per_state(client, tenant)
    body = quote(client, tenant).json()
    assert body["basis"] == "posterior_mean"
    matrix = counts.matrix
    roles = [row_roles(matrix, i) for i in range(1, D + 1)]
    A = sum(r[0] for r in roles)
    B = sum(r[1] for r in roles)
    M = sum(r[2] for r in roles)
    N = sum(r[3] for r in roles)
    g_prior, t_prior = MANUAL["gamma"], MANUAL["theta"]
    g = (g_prior["a"] + A + B + M) / (g_prior["a"] + g_prior["b"] + A + B + M + N)
    t = (t_prior["a"] + A) / (t_prior["a"] + t_prior["b"] + A + B)
    alpha = []
    for i, (a, b, m, n) in enumerate(roles, start=1):
        gamma = (STRENGTH["gamma"] * g + a + b + m) / (STRENGTH["gamma"] + a + b + m + n)
        theta = t if i == C else (STRENGTH["theta"] * t + a) / (STRENGTH["theta"] + a + b)
        alpha.append(gamma * theta)
    assert body["row_parameters"]["shrunk"] is True
    assert body["row_parameters"]["alpha"] == pytest.approx(alpha, rel=1e-12)
    # The frequency is E[h0] over the shared posterior with the rows carried along, as
    # models.PricingPosterior integrates it (checked against a million draws there).
    posterior = FleetPrior.of(
        {part: BetaPrior(MANUAL[part]["a"], MANUAL[part]["b"]) for part in PARTS}
    ).posterior(counts)
    strength = PerStateStrength(
        gamma=StrengthFit(STRENGTH["gamma"], math.nan, 0, 0, False),
        theta=StrengthFit(STRENGTH["theta"], math.nan, 0, 0, False),
    )
    expected = PricingPosterior(
        SPACE, posterior, [1.0], rows=RowShrinkage.of(counts, strength)
    ).frequency()
    assert body["traffic_results"][0]["h0"] == pytest.approx(expected.mean, rel=1e-12)
    assert body["expected_claims_per_year"] == pytest.approx(1000 * expected.mean, rel=1e-12)
    assert body["band"]["draws"] == 4000
    assert body["credibility"]["h0_posterior_mean"] == pytest.approx(expected.mean, rel=1e-12)
    assert body["explanation"]["gross_premium_alpha_halved"] is not None


@pytest.mark.parametrize(
    "overrides",
    [{"conflict_state": 3}, {"conflict_threshold_s": 1.4}, {"alpha": 0.05}, {"beta": 0.7}],
)
def test_the_per_state_family_takes_no_override(
    client: TestClient, tenant: TenantKey, counts: TransitionCounts, overrides: dict[str, float]
) -> None:
    per_state(client, tenant)
    answer = quote(client, tenant, overrides=overrides)
    assert answer.status_code == 422
    (name,) = overrides
    assert [e["pointer"] for e in answer.json()["errors"]] == [f"/overrides/{name}"]


def test_a_calibration_goes_stale_when_the_family_changes(
    client: TestClient, tenant: TenantKey, counts: TransitionCounts
) -> None:
    chain = RiskChain.from_parameters(SPACE, alpha=0.25, beta=0.3, p0=0.85, p3=0.02)
    for index in range(5):  # cross-validation's five folds need five vehicles
        other = simulate_trips(chain, 100, seed=100 + index).counts()
        posted = client.post(
            f"/v1/vehicles/other-{index}/state-counts",
            json={"config": {}, "transition_counts": other.matrix.tolist()},
            headers=tenant.headers,
        )
        assert posted.status_code == 201, posted.text
    rows = [
        {
            "vehicle_id": vehicle,
            "period_start": "2026-01-01",
            "period_end": "2026-12-31",
            "exposure_trips": 5000,
            "claim_count": claims,
        }
        for vehicle, claims in zip(
            ["rows", *(f"other-{index}" for index in range(5))], [3, 1, 4, 1, 5, 2], strict=True
        )
    ]
    calibration = client.post(
        "/v1/calibrations",
        json={"currency": "EUR", "activate": True, "rows": rows},
        headers=tenant.headers,
    )
    assert calibration.status_code == 201, calibration.text
    assert calibration.json()["model_family"] == "paper"
    assert quote(client, tenant).json()["calibration_stale"] is False
    per_state(client, tenant)
    assert quote(client, tenant).json()["calibration_stale"] is True
    read = client.get(
        f"/v1/calibrations/{calibration.json()['calibration_id']}", headers=tenant.headers
    )
    assert read.json()["stale"] is True
    refitted = client.post(
        "/v1/calibrations",
        json={"currency": "EUR", "activate": True, "rows": rows},
        headers=tenant.headers,
    ).json()
    assert refitted["model_family"] == "per_state"
    assert refitted["stale"] is False
    assert quote(client, tenant).json()["calibration_stale"] is False
    # kappa = claims / sum of trips x h0, with each vehicle's per_state h0 as quotes have it.
    h0 = [
        quote(client, tenant, vehicle_id=row["vehicle_id"]).json()["traffic_results"][0]["h0"]
        for row in rows
    ]
    assert refitted["proportional"]["kappa"] == pytest.approx(16 / (5000 * sum(h0)), rel=1e-9)


def test_a_new_vehicle_is_priced_as_the_paper_family_prices_it(
    client: TestClient, tenant: TenantKey
) -> None:
    # Without data every row is the shared point, so the two families are one chain: the
    # same E[h0], band and money (the case that shows the per_state quote integrates).
    made = client.post(
        "/v1/priors",
        json={**MANUAL, "per_state": STRENGTH, "activate": True},
        headers=tenant.headers,
    )
    assert made.status_code == 201, made.text
    paper = quote(client, tenant, vehicle_id="never-seen", new_vehicle=True).json()
    per_state(client, tenant)
    answer = quote(client, tenant, vehicle_id="never-seen", new_vehicle=True)
    assert answer.status_code == 201, answer.text
    body = answer.json()
    g = MANUAL["gamma"]["a"] / (MANUAL["gamma"]["a"] + MANUAL["gamma"]["b"])
    t = MANUAL["theta"]["a"] / (MANUAL["theta"]["a"] + MANUAL["theta"]["b"])
    assert body["profile_version"] is None
    assert body["row_parameters"]["alpha"] == pytest.approx([g * t] * D, rel=1e-12)
    assert body["traffic_results"][0]["h0"] == pytest.approx(
        paper["traffic_results"][0]["h0"], rel=1e-12
    )
    for field in ("pure_premium", "gross_premium"):
        assert body[field] == paper[field]
    assert body["band"]["pure_premium"] == paper["band"]["pure_premium"]
    for level in ("q05", "q50", "q95"):  # the rows' log-ratios are summed by another route
        assert body["band"]["expected_claims_per_year"][level] == pytest.approx(
            paper["band"]["expected_claims_per_year"][level], rel=1e-12
        )
    assert body["credibility"]["h0_posterior_mean"] == pytest.approx(
        paper["credibility"]["h0_posterior_mean"], rel=1e-12
    )


def test_on_the_mle_a_vehicle_the_data_do_not_pin_is_still_a_422(
    client: TestClient, tenant: TenantKey
) -> None:
    matrix = np.zeros((D + 3, D + 3), dtype=np.int64)
    matrix[0, 0], matrix[0, 1], matrix[1, 2], matrix[0, D + 2] = 20, 1, 1, 1
    posted = client.post(
        "/v1/vehicles/rows/state-counts",
        json={"config": {}, "transition_counts": matrix.tolist()},
        headers=tenant.headers,
    )
    assert posted.status_code == 201, posted.text
    per_state(client, tenant)
    answer = quote(client, tenant)
    assert answer.status_code == 422
    # The family takes no override, so the problem names the vehicle, not overrides.alpha.
    assert {e["pointer"] for e in answer.json()["errors"]} == {"/vehicle_id"}
    assert "overrides" not in answer.json()["detail"]
