"""POST /v1/model/solve against the model computed directly."""

from __future__ import annotations

import math

from fastapi.testclient import TestClient

from models import RiskChain, StateSpace, exit_analysis, model_risk_entropy
from tests.app.conftest import TenantKey


def test_solve_returns_the_models_numbers(client: TestClient, tenant: TenantKey) -> None:
    body = {
        "config": {"conflict_threshold_s": 1.4},
        "alpha": 0.02,
        "beta": 0.34,
        "p0_model": {"intercept": 2.0, "slope_per_veh_per_km": -0.03},
        "density_veh_per_km": 25.0,
        "p3": 0.01,
    }
    response = client.post("/v1/model/solve", json=body, headers=tenant.headers)
    assert response.status_code == 200, response.text
    answer = response.json()
    space = StateSpace.from_config(conflict_threshold_s=1.4)
    p0 = 1 / (1 + math.exp(-(2.0 - 0.03 * 25.0)))
    chain = RiskChain.from_parameters(space, alpha=0.02, beta=0.34, p0=p0, p3=0.01)
    analysis = exit_analysis(chain)
    assert answer["conflict_state"] == 5
    assert answer["p0"] == p0
    assert answer["h"] == analysis.exit_probability.tolist()
    assert answer["g_frames"] == analysis.expected_exit_time_frames.tolist()
    assert answer["transition_matrix"] == chain.transition_matrix().tolist()
    assert answer["expected_trip_frames"] == analysis.expected_trip_frames[0]
    entropy = model_risk_entropy(space, analysis)
    assert answer["risk_entropy_s"] == entropy.risk_entropy_s
    assert answer["states"][0] == {
        "index": 0,
        "kind": "free",
        "tta_low_s": None,
        "tta_high_s": -2.4,
    }
    assert answer["states"][5]["kind"] == "conflict"
    assert answer["states"][-1] == {
        "index": 10,
        "kind": "terminal",
        "tta_low_s": None,
        "tta_high_s": None,
    }


def test_unreachable_accident_is_null_with_flags(client: TestClient, tenant: TenantKey) -> None:
    body = {"alpha": 0.0, "beta": 0.3, "p0": 0.5, "p3": 0.1}
    answer = client.post("/v1/model/solve", json=body, headers=tenant.headers).json()
    assert answer["h"][0] == 0.0
    assert answer["g_frames"][0] is None
    assert answer["g_s"][0] is None
    assert answer["accident_reachable"][0] is False
    assert answer["trip_terminates"][0] is False
    assert answer["expected_trip_frames"] is None
    assert answer["risk_entropy_s"] is None


def test_bad_parameters_name_the_field(client: TestClient, tenant: TenantKey) -> None:
    cases = [
        ({"alpha": 0.7, "beta": 0.4, "p0": 0.9, "p3": 0.01}, "beta"),
        ({"alpha": 1.5, "beta": 0.1, "p0": 0.9, "p3": 0.01}, "alpha"),
        ({"alpha": 0.1, "beta": 0.1, "p3": 0.01}, "body"),
        (
            {"alpha": 0.1, "beta": 0.1, "p0": 0.5, "p3": 0.01, "config": {"sigma_s": 0.3}},
            "config.sigma_s",
        ),
        (
            {"alpha": 0.1, "beta": 0.1, "p0": 0.5, "p3": 0.01, "config": {"conflict_state": 9}},
            "config.conflict_state",
        ),
        (
            {
                "alpha": 0.1,
                "beta": 0.1,
                "p0": 0.5,
                "p3": 0.01,
                "config": {"n_intervals": 5000, "frame_period_s": 1e-4},
            },
            "config.n_intervals",
        ),
    ]
    for body, field in cases:
        response = client.post("/v1/model/solve", json=body, headers=tenant.headers)
        assert response.status_code == 422, (body, response.text)
        fields = [e["field"] for e in response.json()["errors"]]
        assert field in fields, (field, fields)
