"""Profiles' goodness of fit and family blocks, and the fit route with drift (docs/model.md, section
13), against the models computed directly on the same counts."""

from __future__ import annotations

import re
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import event, select, update

from app.db.engine import make_engine
from app.db.tables import RiskProfile, Tenant, Vehicle
from models import (
    PARTS,
    RiskChain,
    StateSpace,
    TransitionCounts,
    compare_families,
    goodness_of_fit,
    homogeneity_test,
    simulate_trips,
    split_halves,
    vehicle_dispersion,
)
from tests.app.conftest import TenantKey
from tests.app.trips import drift_cut, recorded_history, simulated_trips

SPACE = StateSpace.from_config()


def thick_counts(seed: int) -> TransitionCounts:
    chain = RiskChain.from_parameters(SPACE, alpha=0.1, beta=0.3, p0=0.8, p3=0.01)
    return simulate_trips(chain, 400, seed=seed).counts()


def post_counts(client: TestClient, tenant: TenantKey, vehicle: str, matrix: Any) -> Any:
    answer = client.post(
        f"/v1/vehicles/{vehicle}/state-counts",
        json={"config": {}, "transition_counts": np.asarray(matrix).tolist()},
        headers=tenant.headers,
    )
    assert answer.status_code == 201, answer.text
    return answer.json()["profile"]


def test_a_profile_carries_the_g_test_and_both_families(
    client: TestClient, tenant: TenantKey
) -> None:
    counts = thick_counts(seed=3)
    profile = post_counts(client, tenant, "thick", counts.matrix)
    expected = goodness_of_fit(counts, seed=0)  # chi-square here: the seed plays no part
    assert expected.p_value_method == "chi_square"
    fit = profile["fit"]
    assert fit["p_value_method"] == "chi_square"
    assert fit["df"] == expected.df == 2 * 8 - 2
    assert np.isclose(fit["g_statistic"], expected.g_statistic, rtol=1e-12)
    assert np.isclose(fit["pearson_x2"], expected.pearson_x2, rtol=1e-12)
    assert np.isclose(fit["p_value"], expected.p_value, rtol=1e-12)
    assert [row["row"] for row in fit["worst_rows"]] == [row.row for row in expected.worst_rows(3)]
    comparison = compare_families(counts)
    families = profile["families"]
    assert families["paper"]["n_parameters"] == 2
    assert families["per_state"]["n_parameters"] == comparison.per_state.n_parameters == 15
    assert np.isclose(families["lr_statistic"], comparison.lr_statistic, rtol=1e-12)
    assert families["preferred"] == comparison.preferred
    read = client.get("/v1/vehicles/thick/profile", headers=tenant.headers).json()
    assert read["fit"] == fit
    assert read["families"] == families


def test_a_thin_vehicle_gets_a_seeded_bootstrap_p_value_that_repeats(
    client: TestClient, tenant: TenantKey
) -> None:
    matrix = thin_matrix()
    first = post_counts(client, tenant, "thin-a", matrix)["fit"]
    second = post_counts(client, tenant, "thin-b", matrix)["fit"]
    assert first["p_value_method"] == "bootstrap"
    assert first["bootstrap_replicates"] == 999
    assert 0 < first["p_value"] <= 1
    assert first == second  # the seed is the counts'


def test_a_vehicle_without_conflict_data_has_no_test(client: TestClient, tenant: TenantKey) -> None:
    matrix = np.zeros((11, 11), dtype=np.int64)
    matrix[0, 0], matrix[0, 10] = 30, 2
    profile = post_counts(client, tenant, "free", matrix)
    assert profile["fit"]["p_value"] is None
    assert profile["fit"]["p_value_method"] is None
    assert profile["fit"]["g_statistic"] is None
    assert profile["families"]["preferred"] is None
    report = client.get("/v1/vehicles/free/fit", headers=tenant.headers).json()
    assert report["drift"] is None
    assert "state counts only" in report["drift_unavailable"]


def test_the_fit_route_lists_every_row_and_finds_a_doubled_alpha(
    client: TestClient, tenant: TenantKey
) -> None:
    older = simulated_trips(40, seed=11, alpha=0.05, beta=0.3, p3=0.004)
    newer = simulated_trips(40, seed=12, alpha=0.1, beta=0.3, p3=0.004)
    matrices = []
    for body in older + newer:
        answer = client.post("/v1/vehicles/drifter/trips", json=body, headers=tenant.headers)
        assert answer.status_code == 201, answer.text
        matrices.append(answer.json()["trip"]["transition_counts"])
    report = client.get("/v1/vehicles/drifter/fit", headers=tenant.headers)
    assert report.status_code == 200, report.text
    body = report.json()
    assert list(body) == [
        "vehicle_id",
        "profile_version",
        "fit",
        "rows",
        "families",
        "drift",
        "drift_unavailable",
        "between_trips",
    ]
    assert [row["row"] for row in body["rows"]] == list(range(1, 9))
    assert body["profile_version"] == 80
    # Cut at the first checkpoint at or past the half point: here the exact cut.
    halves = drift_cut(*recorded_history(matrices))
    exact = split_halves(np.asarray(matrices))
    assert (exact.n_older_trips, exact.n_newer_trips) == (29, 51)
    assert (halves.n_older_trips, halves.n_newer_trips) == (29, 51)
    assert np.array_equal(halves.older, exact.older)
    expected = homogeneity_test(halves.older, halves.newer)
    drift = body["drift"]
    assert list(drift) == [
        "g_statistic",
        "df",
        "p_value",
        "older_trips",
        "newer_trips",
        "count_uploads_left_out",
    ]
    assert (drift["older_trips"], drift["newer_trips"]) == (29, 51)
    assert np.isclose(drift["g_statistic"], expected.g_statistic, rtol=1e-12)
    assert drift["df"] == expected.df
    assert drift["p_value"] < 0.01
    assert drift["count_uploads_left_out"] == 0
    assert body["drift_unavailable"] is None
    # theta = alpha / gamma moved between the halves: its trips differ beyond binomial counts.
    moments = dict(zip(PARTS, recorded_history(matrices)[0].moments, strict=True))
    between = body["between_trips"]
    assert between["trips"] == 80
    for part in ("gamma", "theta", "p0"):
        found = vehicle_dispersion(moments[part])
        assert found is not None
        assert between[part]["statistic"] == pytest.approx(found.statistic, rel=1e-12)
        assert between[part]["df"] == pytest.approx(found.degrees_of_freedom, rel=1e-12)
        assert between[part]["rho"] == pytest.approx(found.rho, rel=1e-12, abs=1e-15)
    assert between["theta"]["p_value"] < 0.01
    # Aggregated counts have no trip order: left out of the halves, and counted.
    client.post(
        "/v1/vehicles/drifter/state-counts",
        json={"config": {}, "transition_counts": matrices[0]},
        headers=tenant.headers,
    )
    again = client.get("/v1/vehicles/drifter/fit", headers=tenant.headers).json()
    assert again["drift"]["count_uploads_left_out"] == 1
    assert again["drift"]["g_statistic"] == pytest.approx(drift["g_statistic"], rel=1e-12)


def test_trips_of_one_chain_show_no_dispersion_and_one_trip_none(
    client: TestClient, tenant: TenantKey
) -> None:
    """The paper's chain draws every trip alike: its trips differ by binomial noise alone, so
    the test does not reject (seeded); a vehicle with one trip, or fed by state counts only,
    has nothing to measure."""
    for body in simulated_trips(30, seed=21, alpha=0.08, beta=0.3, p3=0.01):
        answer = client.post("/v1/vehicles/steady/trips", json=body, headers=tenant.headers)
        assert answer.status_code == 201, answer.text
    between = client.get("/v1/vehicles/steady/fit", headers=tenant.headers).json()["between_trips"]
    assert between["trips"] == 30
    for part in ("gamma", "theta", "p0"):
        assert between[part]["p_value"] > 0.01, (part, between[part])
    (single,) = simulated_trips(1, seed=22)
    client.post("/v1/vehicles/single/trips", json=single, headers=tenant.headers)
    assert (
        client.get("/v1/vehicles/single/fit", headers=tenant.headers).json()["between_trips"]
        is None
    )
    post_counts(client, tenant, "counted", thick_counts(seed=4).matrix)
    assert (
        client.get("/v1/vehicles/counted/fit", headers=tenant.headers).json()["between_trips"]
        is None
    )


def test_the_fit_route_reads_no_trip(client: TestClient, tenant: TenantKey) -> None:
    """Drift comes from the vehicle's trip totals and one checkpoint, read in one statement:
    however many trips it has, the route does not read them (it read every one's counts)."""
    for body in simulated_trips(6, seed=13):
        answer = client.post("/v1/vehicles/reader/trips", json=body, headers=tenant.headers)
        assert answer.status_code == 201, answer.text
    statements: list[str] = []

    def seen(_conn: Any, _cursor: Any, statement: str, *_: Any) -> None:
        statements.append(statement)

    engine = client.app.state.engine  # type: ignore[attr-defined]
    event.listen(engine, "before_cursor_execute", seen)
    try:
        report = client.get("/v1/vehicles/reader/fit", headers=tenant.headers)
    finally:
        event.remove(engine, "before_cursor_execute", seen)
    assert report.status_code == 200, report.text
    assert report.json()["drift"]["older_trips"] + report.json()["drift"]["newer_trips"] == 6
    assert not [s for s in statements if re.search(r"\bFROM trips\b", s)], statements
    assert len([s for s in statements if "drift_checkpoints" in s]) == 1


def test_the_fit_route_of_an_unknown_vehicle_is_a_404(
    client: TestClient, tenant: TenantKey
) -> None:
    answer = client.get("/v1/vehicles/nobody/fit", headers=tenant.headers)
    assert answer.status_code == 404
    assert answer.headers["content-type"].startswith("application/problem+json")


def thin_matrix() -> np.ndarray[Any, np.dtype[np.int64]]:
    """Five moves out of states 1..D: the bootstrap's p-value."""
    matrix = np.zeros((11, 11), dtype=np.int64)
    matrix[0, 0], matrix[0, 1], matrix[1, 2], matrix[2, 1], matrix[1, 0] = 20, 3, 2, 2, 3
    return matrix


@pytest.mark.parametrize("thin", [False, True], ids=["chi-square", "bootstrap"])
def test_a_profile_stored_before_the_blocks_existed_reads_with_them(
    client: TestClient, tenant: TenantKey, database_url: str, thin: bool
) -> None:
    matrix = thin_matrix() if thin else thick_counts(seed=5).matrix
    stored = post_counts(client, tenant, "legacy", matrix)
    assert stored["fit"]["p_value_method"] == ("bootstrap" if thin else "chi_square")
    engine = make_engine(database_url)
    try:
        with engine.begin() as connection:
            row = connection.execute(
                select(RiskProfile.id, RiskProfile.body)
                .join(Vehicle, Vehicle.id == RiskProfile.vehicle_pk)
                .join(Tenant, Tenant.id == Vehicle.tenant_id)
                .where(Vehicle.vehicle_id == "legacy", Tenant.name == tenant.name)
            ).one()
            body = {k: v for k, v in row.body.items() if k not in ("fit", "families")}
            connection.execute(
                update(RiskProfile).where(RiskProfile.id == row.id).values(body=body)
            )
    finally:
        engine.dispose()
    read = client.get("/v1/vehicles/legacy/profile", headers=tenant.headers).json()
    assert read["fit"] == stored["fit"]
    assert read["families"] == stored["families"]
