"""POST /v1/vehicles/{id}/trips: counting, refits, duplicates, errors that change nothing."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.schemas.trips import TripSummaryOut
from app.services.trip_summaries import trip_summary_json, trip_summary_out
from models import StateSpace, Telemetry, count_trip, fit_risk_model
from tests.app.conftest import TenantKey
from tests.app.trips import SPACE, simulated_trips


def post(client: TestClient, tenant: TenantKey, vehicle: str, body: dict[str, object]) -> dict:  # type: ignore[type-arg]
    response = client.post(f"/v1/vehicles/{vehicle}/trips", json=body, headers=tenant.headers)
    assert response.status_code in (200, 201), response.text
    return response.json()  # type: ignore[no-any-return]


def test_trips_add_up_to_the_model_fit_of_the_same_frames(
    client: TestClient, tenant: TenantKey
) -> None:
    bodies = simulated_trips(6, seed=11)
    for version, body in enumerate(bodies, start=1):
        answer = post(client, tenant, "car-1", body)
        assert answer["profile"]["version"] == version
        assert not answer["duplicate"]
    # Independent reference: count and fit the same frames with models directly.
    total = None
    for body in bodies:
        frames = body["frames"]
        ttc = np.array([np.nan if v is None else v for v in frames["ttc_s"]])
        trip = count_trip(Telemetry.from_columns(frames["t_s"], ttc_s=ttc), SPACE)
        total = trip.counts if total is None else total + trip.counts
    assert total is not None
    fit = fit_risk_model(total)
    profile = client.get("/v1/vehicles/car-1/profile", headers=tenant.headers).json()
    assert profile["transition_counts"] == total.matrix.tolist()
    assert profile["n_trips"] == 6
    assert profile["alpha"] == fit.alpha.value
    assert profile["beta"] == fit.beta.value
    assert profile["alpha_ci95"] == {"low": fit.alpha.ci95_low, "high": fit.alpha.ci95_high}
    assert profile["p3"] == fit.p3.value


def test_rows_and_columns_count_the_same(client: TestClient, tenant: TenantKey) -> None:
    body = simulated_trips(1, seed=5)[0]
    frames = body["frames"]
    rows = [{"t_s": t, "ttc_s": ttc} for t, ttc in zip(frames["t_s"], frames["ttc_s"], strict=True)]
    by_columns = post(client, tenant, "car-col", body)
    by_rows = post(client, tenant, "car-row", {**body, "frames": rows})
    assert by_rows["trip"] == by_columns["trip"]


def test_the_same_trip_posted_again_is_not_counted_twice(
    client: TestClient, tenant: TenantKey
) -> None:
    body = simulated_trips(1, seed=7)[0]
    first = post(client, tenant, "car-dup", body)
    again = client.post("/v1/vehicles/car-dup/trips", json=body, headers=tenant.headers)
    assert again.status_code == 200
    assert again.json()["duplicate"] is True
    assert again.json()["profile"] == first["profile"]  # no refit, same version
    # The same frames as rows are the same trip too.
    frames = body["frames"]
    rows = [{"t_s": t, "ttc_s": v} for t, v in zip(frames["t_s"], frames["ttc_s"], strict=True)]
    as_rows = client.post(
        "/v1/vehicles/car-dup/trips", json={**body, "frames": rows}, headers=tenant.headers
    )
    assert as_rows.status_code == 200
    assert as_rows.json()["duplicate"] is True
    changed = {**body, "frames": {**frames, "t_s": [t * 1.01 for t in frames["t_s"]]}}
    conflict = client.post("/v1/vehicles/car-dup/trips", json=changed, headers=tenant.headers)
    assert conflict.status_code == 409
    assert conflict.json()["errors"][0]["field"] == "trip_id"
    profile = client.get("/v1/vehicles/car-dup/profile", headers=tenant.headers).json()
    assert profile["version"] == 1
    assert profile["n_trips"] == 1


def test_bad_telemetry_names_field_and_frame_and_changes_nothing(
    client: TestClient, tenant: TenantKey
) -> None:
    post(client, tenant, "car-bad", simulated_trips(1, seed=3)[0])
    cases = [
        ({"t_s": [0.0, 0.1, 0.1], "ttc_s": [None, 2.0, 1.0]}, "frames.t_s", 2),
        (
            {
                "t_s": [0.0, 0.1],
                "x_follow_m": [0, 1],
                "v_follow_mps": [10, -1],
                "x_lead_m": [30, 30],
                "v_lead_mps": [5, 5],
                "length_m": [4, 4],
            },
            "frames.v_follow_mps",
            1,
        ),
        (
            {
                "t_s": [0.0, 0.1],
                "gap_m": [10.0, None],
                "v_follow_mps": [5, 5],
                "v_lead_mps": [4, 3],
            },
            "frames.v_lead_mps",
            1,
        ),
        ({"t_s": [0.0, 0.1], "ttc_s": [1.0, -0.5]}, "frames.ttc_s", 1),
    ]
    for frames, field, index in cases:
        response = client.post(
            "/v1/vehicles/car-bad/trips",
            json={"trip_id": f"bad-{field}", "frames": frames},
            headers=tenant.headers,
        )
        assert response.status_code == 422, response.text
        assert response.headers["content-type"] == "application/problem+json"
        problem = response.json()
        assert problem["errors"][0]["field"] == field
        assert problem["errors"][0]["index"] == index
    for body, field in (
        ({"trip_id": "x", "frames": {"t_s": [0.0, "1"], "ttc_s": [1.0, 2.0]}}, "frames"),
        ({"trip_id": "x", "frames": {"t_s": [0.0], "ttc_s": [1.0]}, "colour": "red"}, "colour"),
        (
            {
                "trip_id": "x",
                "frames": {"t_s": [0.0], "ttc_s": [1.0], "gap_m": [3.0]},
                "density_veh_per_km": 5,
            },
            "frames.ttc_s",
        ),
    ):
        response = client.post("/v1/vehicles/car-bad/trips", json=body, headers=tenant.headers)
        assert response.status_code == 422, response.text
        assert any(e["field"].startswith(field) for e in response.json()["errors"]), response.text
    profile = client.get("/v1/vehicles/car-bad/profile", headers=tenant.headers).json()
    assert profile["version"] == 1
    assert profile["n_trips"] == 1


def test_flow_and_speed_give_the_density(client: TestClient, tenant: TenantKey) -> None:
    body = simulated_trips(1, seed=9)[0]
    answer = post(
        client, tenant, "car-flow", {**body, "flow_veh_per_h": 1800, "speed_km_per_h": 60}
    )
    assert answer["trip"]["density_veh_per_km"] == 30.0
    missing = client.post(
        "/v1/vehicles/car-flow/trips",
        json={**body, "trip_id": "no-speed", "flow_veh_per_h": 1800},
        headers=tenant.headers,
    )
    assert missing.status_code == 422
    assert missing.json()["errors"][0]["field"] == "speed_km_per_h"


def test_a_body_over_the_limit_is_refused(client: TestClient, tenant: TenantKey) -> None:
    huge = b'{"trip_id": "big", "frames": {"t_s": [' + b"0.0," * 3_000_000 + b"0.0]}}"
    response = client.post(
        "/v1/vehicles/car-big/trips",
        content=huge,
        headers={**tenant.headers, "Content-Type": "application/json"},
    )
    assert response.status_code == 413
    assert response.headers["content-type"] == "application/problem+json"
    assert client.get("/v1/vehicles/car-big/profile", headers=tenant.headers).status_code == 404


def test_tenant_state_space_is_used_for_new_vehicles(client: TestClient, tenant: TenantKey) -> None:
    body = simulated_trips(1, seed=2)[0]
    answer = post(client, tenant, "car-default", body)
    assert answer["profile"]["config"]["n_intervals"] == StateSpace.from_config().n_intervals
    assert answer["profile"]["config"]["conflict_state"] == 2


def test_malformed_trip_bodies_name_the_field(client: TestClient, tenant: TenantKey) -> None:
    cases: list[tuple[bytes, str, int | None]] = [
        (b"{not json", "body", None),
        (b'{"trip_id": "x"}', "frames", None),
        (b'{"trip_id": "x", "frames": {"t_s": [0, 1], "speed": [1, 2]}}', "frames.speed", None),
        (b'{"trip_id": "x", "frames": {"t_s": [0, null], "ttc_s": [1, 2]}}', "frames.t_s", 1),
        (b'{"trip_id": "x", "frames": {"t_s": [0, 1], "ttc_s": [1, true]}}', "frames.ttc_s", 1),
        (b'{"trip_id": "x", "frames": {"t_s": [0, 1], "ttc_s": [1, 1e999]}}', "body", None),
        (b'{"trip_id": "x", "frames": [{"t_s": 0}, {"t_s": "1"}]}', "frames[1].t_s", None),
        (b'{"trip_id": "", "frames": {"t_s": [0]}}', "trip_id", None),
    ]
    for body, field, index in cases:
        response = client.post(
            "/v1/vehicles/car-m/trips",
            content=body,
            headers={**tenant.headers, "Content-Type": "application/json"},
        )
        assert response.status_code == 422, (body, response.text)
        first = response.json()["errors"][0]
        assert first["field"] == field, (body, first)
        assert first["index"] == index, (body, first)
    assert client.get("/v1/vehicles/car-m/profile", headers=tenant.headers).status_code == 404


@pytest.mark.parametrize(
    ("ttc_s", "density"),
    [([np.nan, np.nan], None), ([3.0, 1.9, 0.0, np.nan, 2.2], 12.5), ([1.9, 1.7], 0.0)],
)
def test_the_stored_summary_is_the_api_summary_in_its_json_form(
    ttc_s: list[float], density: float | None
) -> None:
    """Batches store `trip_summary_json` directly; single posts validate it first. Both store
    the counts apart, as a record."""
    t = np.arange(len(ttc_s)) * SPACE.frame_period_s
    trip = count_trip(Telemetry.from_columns(t, ttc_s=ttc_s), SPACE, density_veh_per_km=density)
    stored = trip_summary_json("trip-1", trip, density)
    shown = trip_summary_out("trip-1", trip, density)
    assert shown.model_dump(mode="json", exclude={"transition_counts"}) == stored
    assert shown.transition_counts == trip.counts.matrix.tolist()
    assert TripSummaryOut.model_fields.keys() - {"transition_counts"} == stored.keys()
    assert stored["min_ttc_s"] == (
        None if np.isnan(ttc_s).all() else min(np.nan_to_num(ttc_s, nan=np.inf))
    )
