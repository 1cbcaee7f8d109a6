"""Each trip's compact counts and each vehicle's trip history (`services.trip_history`): kept by
single posts and batch jobs alike, once per trip, in the trip's own transaction.

The references are the trips themselves: their counts as the API answered them (and as
`count_trip` counts their frames), summed in Python's integers, and the history the model builds
from them one trip at a time (`models.TripHistory`, whose splits tests/models/
test_trip_history.py checks against `split_halves`).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.config import Settings
from app.db import repositories
from app.db import trip_history as sums_table
from app.db.engine import make_engine, make_session_factory, make_write_engine
from app.db.tables import DriftCheckpoint, Tenant, Trip, TripSums, Vehicle
from app.main import create_app
from app.services import trip_history
from app.services.count_records import unpack_counts
from app.services.stored_counts import moments_from_json
from models import (
    PARTS,
    PartCounts,
    PartMoments,
    Telemetry,
    TransitionCounts,
    TripHistory,
    count_trip,
    homogeneity_test,
)
from tests.app.conftest import TenantKey
from tests.app.test_batches import as_csv, upload, wait
from tests.app.trips import SPACE, drift_cut, recorded_history, simulated_trips


@pytest.fixture(scope="module")
def batch_client(
    settings: Settings, tmp_path_factory: pytest.TempPathFactory, client: TestClient
) -> Iterator[TestClient]:
    """The service with its batch worker, groups of two trips (so a job is several
    transactions) and a job's own failure tried again once."""
    small = settings.model_copy(
        update={
            "run_batch_worker": True,
            "batch_trip_memory_mb": 0.01,
            "batch_max_attempts": 2,
            "batch_poll_s": 0.05,
            "batch_dir": str(tmp_path_factory.mktemp("history-spool")),
        }
    )
    with TestClient(create_app(small), raise_server_exceptions=False) as test_client:
        yield test_client


def counts_of(body: dict[str, Any]) -> TransitionCounts:
    frames = body["frames"]
    ttc = np.array([np.nan if v is None else v for v in frames["ttc_s"]])
    return count_trip(Telemetry.from_columns(frames["t_s"], ttc_s=ttc), SPACE).counts


def csv_of(vehicle: str, bodies: list[dict[str, Any]]) -> bytes:
    return as_csv(
        [
            {"vehicle_id": vehicle, "trip_id": body["trip_id"], "t_s": t, "ttc_s": ttc}
            for body in bodies
            for t, ttc in zip(body["frames"]["t_s"], body["frames"]["ttc_s"], strict=True)
        ]
    )


def vehicle_pk_of(database_url: str, tenant: TenantKey, vehicle: str) -> int:
    engine = make_engine(database_url)
    try:
        with engine.connect() as connection:
            return int(
                connection.execute(
                    select(Vehicle.id)
                    .join(Tenant, Tenant.id == Vehicle.tenant_id)
                    .where(Tenant.name == tenant.name, Vehicle.vehicle_id == vehicle)
                ).scalar_one()
            )
    finally:
        engine.dispose()


def stored(database_url: str, tenant: TenantKey, vehicle: str) -> dict[str, Any]:
    """The vehicle's trips (in recorded order), sums and checkpoints as stored."""
    pk = vehicle_pk_of(database_url, tenant, vehicle)
    engine = make_engine(database_url)
    try:
        with engine.connect() as connection:
            trips = connection.execute(
                select(Trip.trip_id, Trip.counts).where(Trip.vehicle_pk == pk).order_by(Trip.id)
            ).all()
            sums = connection.execute(select(TripSums).where(TripSums.vehicle_pk == pk)).one()
            checkpoints = connection.execute(
                select(DriftCheckpoint.n_trips, DriftCheckpoint.transitions, DriftCheckpoint.counts)
                .where(DriftCheckpoint.vehicle_pk == pk)
                .order_by(DriftCheckpoint.n_trips)
            ).all()
    finally:
        engine.dispose()
    n = SPACE.n_states
    return {
        "trip_ids": [trip_id for trip_id, _ in trips],
        "matrices": [unpack_counts(record, n) for _, record in trips],
        "sums": sums,
        "checkpoints": [(k, s, unpack_counts(record, n).tolist()) for k, s, record in checkpoints],
    }


def post(client: TestClient, tenant: TenantKey, vehicle: str, body: dict[str, Any]) -> int:
    answer = client.post(f"/v1/vehicles/{vehicle}/trips", json=body, headers=tenant.headers)
    assert answer.status_code in (200, 201), answer.text
    return answer.status_code


def test_single_posts_and_batches_keep_the_sums_and_checkpoints_of_their_trips(
    batch_client: TestClient,
    tenant: TenantKey,
    database_url: str,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    bodies = simulated_trips(26, seed=19, p3=0.01)
    rng = np.random.default_rng(19)
    order = list(rng.permutation(len(bodies)))
    singles, batched, late = order[:6], order[6:16], order[16:]
    for index in singles:
        assert post(batch_client, tenant, "mixed", bodies[index]) == 201
    for index in rng.choice(singles, 2, replace=False):  # posted again: nothing changes
        assert post(batch_client, tenant, "mixed", bodies[index]) == 200
    # A batch of new trips and two recorded ones, whose third group fails once: the job is
    # run again, its first groups' trips then duplicates. (Only this vehicle's groups are
    # counted: the worker may take other tests' jobs meanwhile.)
    real = trip_history.record_trips
    vehicle_pk = vehicle_pk_of(database_url, tenant, "mixed")
    calls = {"n": 0}

    def fails_once(session: Session, pk: int, *args: Any) -> None:
        calls["n"] += pk == vehicle_pk
        if pk == vehicle_pk and calls["n"] == 3:
            raise RuntimeError("a failure inside the group's transaction")
        real(session, pk, *args)

    monkeypatch.setattr(trip_history, "record_trips", fails_once)
    log = csv_of("mixed", [bodies[i] for i in [*batched, *singles[:2]]])
    job = wait(batch_client, tenant, upload(batch_client, tenant, log, "text/csv")["job_id"])
    assert job["status"] == "succeeded", job["errors"]
    assert job["attempts"] == 2
    monkeypatch.setattr(trip_history, "record_trips", real)
    before = stored(database_url, tenant, "mixed")
    # The same log again: every trip a duplicate, nothing stored changes.
    again = wait(batch_client, tenant, upload(batch_client, tenant, log, "text/csv")["job_id"])
    assert again["progress"]["trips_duplicate"] == len(batched) + 2
    after = stored(database_url, tenant, "mixed")
    assert after["sums"] == before["sums"]
    assert after["checkpoints"] == before["checkpoints"]
    for index in late:
        assert post(batch_client, tenant, "mixed", bodies[index]) == 201
    found = stored(database_url, tenant, "mixed")
    check_against_trips(found, bodies)
    # The fit route's drift cuts at the model's checkpoint.
    halves = drift_cut(*recorded_history(found["matrices"]))
    expected = homogeneity_test(halves.older, halves.newer)
    drift = batch_client.get("/v1/vehicles/mixed/fit", headers=tenant.headers).json()["drift"]
    assert (drift["older_trips"], drift["newer_trips"]) == (
        halves.n_older_trips,
        halves.n_newer_trips,
    )
    assert drift["g_statistic"] == pytest.approx(expected.g_statistic, rel=1e-12)
    assert drift["df"] == expected.df


def check_against_trips(found: dict[str, Any], bodies: list[dict[str, Any]]) -> None:
    by_id = {body["trip_id"]: body for body in bodies}
    assert sorted(found["trip_ids"]) == sorted(by_id)  # each trip once
    matrices = found["matrices"]
    for trip_id, matrix in zip(found["trip_ids"], matrices, strict=True):
        assert matrix.tolist() == counts_of(by_id[trip_id]).matrix.tolist()
    sums = found["sums"]
    assert sums.n_trips == len(bodies)
    assert unpack_counts(sums.counts, SPACE.n_states).tolist() == np.sum(matrices, axis=0).tolist()
    parts = [PartCounts.of(TransitionCounts.from_matrix(SPACE, m)) for m in matrices]
    moments = moments_from_json(sums.moments)
    for index, name in enumerate(PARTS):
        pairs = [counts.part(name) for counts in parts]
        assert moments[index] == PartMoments(
            sum_k=sum(k for k, _ in pairs),
            sum_n=sum(n for _, n in pairs),
            sum_k2=sum(k * k for k, _ in pairs),
            sum_kn=sum(k * n for k, n in pairs),
            sum_n2=sum(n * n for _, n in pairs),
            sum_n3=sum(n**3 for _, n in pairs),
        )
    history, checkpoints = recorded_history(matrices)
    assert sums.transitions == history.transitions
    assert found["checkpoints"] == [
        (cp.n_trips, cp.transitions, cp.counts.tolist()) for cp in checkpoints
    ]
    assert len(found["checkpoints"]) <= 65


def test_a_trip_refused_after_its_counting_leaves_the_history_as_it_was(
    client: TestClient, tenant: TenantKey, database_url: str
) -> None:
    """The history is written in the trip's transaction: a trip that would take the vehicle's
    counts past 2^62 is refused (a 422) after `record_trips` ran, and nothing of it stays."""
    first, second = simulated_trips(2, seed=23)
    assert post(client, tenant, "full", first) == 201
    before = stored(database_url, tenant, "full")
    # Stays in state 0 that take the vehicle's frames to 2^62, the most it may hold (in
    # entries of at most 2^53).
    frames = len(first["frames"]["t_s"])
    filler = [{"from": 0, "to": 0, "count": 2**53}] * 511
    filler.append({"from": 0, "to": 0, "count": 2**53 - frames})
    answer = client.post(
        "/v1/vehicles/full/state-counts",
        json={"config": {}, "transitions": filler},
        headers=tenant.headers,
    )
    assert answer.status_code == 201, answer.text
    refused = client.post("/v1/vehicles/full/trips", json=second, headers=tenant.headers)
    assert refused.status_code == 422, refused.text
    after = stored(database_url, tenant, "full")
    assert after["sums"] == before["sums"]
    assert after["checkpoints"] == before["checkpoints"]
    assert after["trip_ids"] == before["trip_ids"]


def test_a_duplicate_answers_byte_for_byte_what_the_first_post_did(
    client: TestClient, tenant: TenantKey
) -> None:
    body = simulated_trips(1, seed=29)[0]
    first = client.post("/v1/vehicles/echo/trips", json=body, headers=tenant.headers)
    again = client.post("/v1/vehicles/echo/trips", json=body, headers=tenant.headers)
    assert (first.status_code, again.status_code) == (201, 200)
    assert again.content == first.content.replace(b'"duplicate":false', b'"duplicate":true')


def test_moments_past_64_bits_are_stored_exactly(
    database_url: str, client: TestClient, tenant: TenantKey
) -> None:
    assert post(client, tenant, "big", simulated_trips(1, seed=31)[0]) == 201
    huge = PartMoments(2**62, 2**62 + 1, 2**124, 2**124 + 2**62, 2**124 + 2**63 + 1, 2**186 + 1)
    history = TripHistory(
        n_trips=2,
        transitions=2**62,
        counts=np.zeros((SPACE.n_states, SPACE.n_states), dtype=np.int64),
        moments=(huge,) * len(PARTS),
    )
    engine = make_write_engine(make_engine(database_url))
    try:
        sessions = make_session_factory(engine)
        with sessions.begin() as session:
            vehicle = repositories.get_vehicle(session, tenant_pk(session, tenant), "big")
            assert vehicle is not None
            sums_table.save_sums(session, vehicle.id, trip_history.stored_sums(history))
        with sessions.begin() as session:
            read = sums_table.get_sums(session, vehicle.id)
        assert read is not None
        assert moments_from_json(read.moments) == (huge,) * len(PARTS)
        assert read.transitions == 2**62
    finally:
        engine.dispose()


def tenant_pk(session: Session, tenant: TenantKey) -> int:
    return int(session.scalar(select(Tenant.id).where(Tenant.name == tenant.name)) or 0)
