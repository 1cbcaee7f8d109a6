"""POST /v1/vehicles/{id}/state-counts and profile history."""

from __future__ import annotations

from typing import Any

from fastapi.testclient import TestClient

from models import StateSpace, TransitionCounts, fit_risk_model
from tests.app.conftest import TenantKey

SPARSE: dict[str, Any] = {
    "config": {},
    "transitions": [
        {"from": 0, "to": 0, "count": 900},
        {"from": 0, "to": 1, "count": 60},
        {"from": 0, "to": 10, "count": 15},
        {"from": 1, "to": 2, "count": 50},
        {"from": 1, "to": 1, "count": 20},
        {"from": 1, "to": 0, "count": 10},
        {"from": 2, "to": 2, "count": 70},
        {"from": 2, "to": 1, "count": 25},
        {"from": 2, "to": 3, "count": 25},
        {"from": 3, "to": 2, "count": 24},
        {"from": 3, "to": 4, "count": 1},
        {"from": 4, "to": 3, "count": 1},
    ],
}


def dense(sparse: dict[str, Any]) -> list[list[int]]:
    matrix = [[0] * 11 for _ in range(11)]
    for item in sparse["transitions"]:
        matrix[item["from"]][item["to"]] += item["count"]
    return matrix


def test_sparse_and_dense_counts_fit_like_the_model(client: TestClient, tenant: TenantKey) -> None:
    first = client.post(
        "/v1/vehicles/fleet-1/state-counts", json={**SPARSE, "n_trips": 15}, headers=tenant.headers
    )
    assert first.status_code == 201, first.text
    second = client.post(
        "/v1/vehicles/fleet-2/state-counts",
        json={"config": {}, "transition_counts": dense(SPARSE), "n_trips": 15},
        headers=tenant.headers,
    )
    assert (
        second.json()["profile"]["transition_counts"]
        == first.json()["profile"]["transition_counts"]
    )
    fit = fit_risk_model(
        TransitionCounts.from_matrix(StateSpace.from_config(), dense(SPARSE), n_trips=15)
    )
    profile = first.json()["profile"]
    assert profile["alpha"] == fit.alpha.value
    assert profile["beta"] == fit.beta.value
    assert profile["n_trips"] == 15


def test_upload_id_makes_a_retry_safe(client: TestClient, tenant: TenantKey) -> None:
    body = {**SPARSE, "upload_id": "u-1"}
    assert (
        client.post(
            "/v1/vehicles/fleet-3/state-counts", json=body, headers=tenant.headers
        ).status_code
        == 201
    )
    again = client.post("/v1/vehicles/fleet-3/state-counts", json=body, headers=tenant.headers)
    assert again.status_code == 200
    assert again.json()["duplicate"] is True
    assert again.json()["profile"]["version"] == 1
    changed = {**body, "n_trips": 3}
    assert (
        client.post(
            "/v1/vehicles/fleet-3/state-counts", json=changed, headers=tenant.headers
        ).status_code
        == 409
    )


def test_counts_under_another_config_conflict(client: TestClient, tenant: TenantKey) -> None:
    assert (
        client.post(
            "/v1/vehicles/fleet-4/state-counts", json=SPARSE, headers=tenant.headers
        ).status_code
        == 201
    )
    other = client.post(
        "/v1/vehicles/fleet-4/state-counts",
        json={**SPARSE, "config": {"conflict_threshold_s": 1.4}},
        headers=tenant.headers,
    )
    assert other.status_code == 409
    assert other.json()["errors"][0]["field"] == "config"


def test_impossible_counts_are_named(client: TestClient, tenant: TenantKey) -> None:
    matrix = dense(SPARSE)
    matrix[9][0] = 1  # leaving the crash state
    response = client.post(
        "/v1/vehicles/fleet-5/state-counts",
        json={"config": {}, "transition_counts": matrix},
        headers=tenant.headers,
    )
    assert response.status_code == 422
    assert response.json()["errors"][0]["field"] == "transition_counts[9][0]"
    out_of_range = {"config": {}, "transitions": [{"from": 0, "to": 11, "count": 1}]}
    response = client.post(
        "/v1/vehicles/fleet-5/state-counts", json=out_of_range, headers=tenant.headers
    )
    assert response.status_code == 422
    assert response.json()["errors"][0]["field"] == "transitions[0].to"
    assert client.get("/v1/vehicles/fleet-5/profile", headers=tenant.headers).status_code == 404


def test_every_post_is_a_new_profile_version(client: TestClient, tenant: TenantKey) -> None:
    for _ in range(3):
        assert (
            client.post(
                "/v1/vehicles/fleet-6/state-counts", json=SPARSE, headers=tenant.headers
            ).status_code
            == 201
        )
    page = client.get(
        "/v1/vehicles/fleet-6/profiles", params={"limit": 2}, headers=tenant.headers
    ).json()
    assert [p["version"] for p in page["items"]] == [3, 2]
    rest = client.get(
        "/v1/vehicles/fleet-6/profiles",
        params={"limit": 2, "cursor": page["next_cursor"]},
        headers=tenant.headers,
    ).json()
    assert [p["version"] for p in rest["items"]] == [1]
    assert rest["next_cursor"] is None
    assert rest["items"][0]["n_trips"] == 0
    latest = client.get("/v1/vehicles/fleet-6/profile", headers=tenant.headers).json()
    assert latest == page["items"][0]
    assert latest["transition_counts"][0][0] == 3 * 900
    bad = client.get(
        "/v1/vehicles/fleet-6/profiles", params={"cursor": "abc"}, headers=tenant.headers
    )
    assert bad.status_code == 422
