"""The ORM tables and the Alembic migrations agree, the migrations revert, and 0007 converts the
trips stored before it."""

from __future__ import annotations

import json

import numpy as np
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from fastapi.testclient import TestClient
from sqlalchemy import inspect, text

from app.config import Settings
from app.db import tables as _tables  # noqa: F401 - registers the tables
from app.db.base import Base
from app.db.engine import make_engine
from app.db.migrate import alembic_config
from app.main import create_app
from app.services.listing_columns import quote_columns
from app.services.stored_counts import moments_from_json
from tests.app.conftest import TenantKey
from tests.app.test_trip_history import stored
from tests.app.trips import drift_cut, recorded_history, simulated_trips


def test_models_match_migrations(database_url: str, client: TestClient) -> None:
    engine = make_engine(database_url)
    with engine.connect() as connection:
        context = MigrationContext.configure(connection, opts={"compare_type": True})
        differences = compare_metadata(context, Base.metadata)
    engine.dispose()
    assert differences == []


def test_migrations_downgrade_and_upgrade_on_an_empty_database(tmp_path: object) -> None:
    url = f"sqlite:///{tmp_path}/roundtrip.db"
    config = alembic_config(url)
    command.upgrade(config, "head")
    engine = make_engine(url)
    assert set(inspect(engine).get_table_names()) >= set(Base.metadata.tables)
    command.downgrade(config, "base")
    assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
    command.upgrade(config, "head")
    assert set(inspect(engine).get_table_names()) >= set(Base.metadata.tables)
    engine.dispose()


KEY = "migration-key-0123456789abcdef0123456789"


def trip_member(answer: bytes) -> bytes:
    """The `trip` member of a trip post's answer, as the bytes the service sent."""
    text = answer.decode()
    prefix = '{"trip":'
    assert text.startswith(prefix)
    _, end = json.JSONDecoder().raw_decode(text, len(prefix))
    return answer[len(prefix) : end]


def test_trips_stored_before_0007_are_converted_and_converted_back(new_database_url: str) -> None:
    """Trips as 0006 stores them (their summaries with the dense counts, what a post answered)
    get their compact records, their vehicle's sums and checkpoints; the service then answers
    a duplicate byte for byte as it did, and the downgrade gives the summaries back."""
    config = alembic_config(new_database_url)
    settings = Settings(database_url=new_database_url, bootstrap_api_key=KEY)
    headers = {"Authorization": f"Bearer {KEY}"}
    bodies = simulated_trips(20, seed=41, p3=0.01)
    with TestClient(create_app(settings)) as service:
        answers = [
            service.post("/v1/vehicles/old-car/trips", json=body, headers=headers)
            for body in bodies
        ]
        assert all(answer.status_code == 201 for answer in answers)
        matrix = np.zeros((11, 11), dtype=int)
        matrix[0, 0], matrix[1, 1], matrix[0, 10] = 5, 2, 1
        posted = service.post(
            "/v1/vehicles/counts-only/state-counts",
            json={"config": {}, "transition_counts": matrix.tolist()},
            headers=headers,
        )
        assert posted.status_code == 201, posted.text
    shown = [answer.json()["trip"] for answer in answers]
    engine = make_engine(new_database_url)
    try:
        command.downgrade(config, "0006")
        with engine.connect() as connection:
            summaries = (
                connection.execute(text("SELECT summary FROM trips ORDER BY id")).scalars().all()
            )
        assert [json.loads(s) if isinstance(s, str) else s for s in summaries] == shown
        assert not {"trip_sums", "drift_checkpoints"} & set(inspect(engine).get_table_names())
        assert "counts" not in {c["name"] for c in inspect(engine).get_columns("trips")}

        command.upgrade(config, "head")
        found = stored(new_database_url, TenantKey("default", KEY), "old-car")
        matrices = [np.array(trip["transition_counts"]) for trip in shown]
        assert [m.tolist() for m in found["matrices"]] == [m.tolist() for m in matrices]
        history, checkpoints = recorded_history(matrices)
        assert (found["sums"].n_trips, found["sums"].transitions) == (20, history.transitions)
        assert moments_from_json(found["sums"].moments) == history.moments
        assert found["checkpoints"] == [
            (cp.n_trips, cp.transitions, cp.counts.tolist()) for cp in checkpoints
        ]
        with engine.connect() as connection:
            kept = connection.execute(text("SELECT summary FROM trips ORDER BY id")).scalars()
            assert [json.loads(s) if isinstance(s, str) else s for s in kept] == [
                {k: v for k, v in trip.items() if k != "transition_counts"} for trip in shown
            ]
            assert connection.scalar(text("SELECT count(*) FROM trip_sums")) == 1
    finally:
        engine.dispose()
    with TestClient(create_app(settings)) as service:
        again = service.post("/v1/vehicles/old-car/trips", json=bodies[3], headers=headers)
        assert again.status_code == 200
        assert trip_member(again.content) == trip_member(answers[3].content)
        report = service.get("/v1/vehicles/old-car/fit", headers=headers).json()
        halves = drift_cut(history, checkpoints)
        assert report["drift"]["older_trips"] == halves.n_older_trips
        assert (
            "state counts only"
            in service.get("/v1/vehicles/counts-only/fit", headers=headers).json()[
                "drift_unavailable"
            ]
        )


QUOTE_COLUMNS = "SELECT quote_id, basis, frequency, pricing_basis, run_id FROM quotes ORDER BY id"
VEHICLE_COLUMNS = (
    "SELECT vehicle_id, latest_h0, latest_n_trips, latest_n_frames, latest_fitted_at "
    "FROM vehicles ORDER BY id"
)


def test_quotes_and_profiles_stored_before_0009_get_their_listing_columns(
    new_database_url: str,
) -> None:
    """Quotes (per trip, per hour, of exposure 0, of a new vehicle, on either basis) and
    profiles written by the service, taken back to 0008 and upgraded again: the backfill
    writes exactly what the service wrote with them, and the downgrade drops the columns."""
    config = alembic_config(new_database_url)
    settings = Settings(database_url=new_database_url, bootstrap_api_key=KEY)
    headers = {"Authorization": f"Bearer {KEY}"}
    quote = {"currency": "EUR", "severity": {"mean": 4500, "cv": 1.2}}
    with TestClient(create_app(settings)) as service:
        for index, body in enumerate(simulated_trips(6, seed=43, p3=0.01)):
            posted = service.post(f"/v1/vehicles/car-{index % 3}/trips", json=body, headers=headers)
            assert posted.status_code == 201, posted.text
        exposures = [
            {"trips_per_year": 1200},
            {"driving_hours_per_year": 350},
            {"trips_per_year": 0},
        ]
        bodies = []
        for index, exposure in enumerate(exposures):
            answer = service.post(
                "/v1/quotes",
                json={**quote, "vehicle_id": f"car-{index}", "exposure": exposure},
                headers=headers,
            )
            assert answer.status_code == 201, answer.text
            bodies.append(answer.json())
        manual = {
            "source": "manual",
            "gamma": {"a": 3.0, "b": 7.0},
            "theta": {"a": 2.0, "b": 4.0},
            "p3": {"a": 2.0, "b": 198.0},
            "p0": {"a": 90.0, "b": 10.0},
            "activate": True,
        }
        assert service.post("/v1/priors", json=manual, headers=headers).status_code == 201
        for vehicle, extra in (("car-0", {}), ("brand-new", {"new_vehicle": True})):
            answer = service.post(
                "/v1/quotes",
                json={**quote, "vehicle_id": vehicle, "exposure": exposures[0], **extra},
                headers=headers,
            )
            assert answer.status_code == 201, answer.text
            bodies.append(answer.json())
    engine = make_engine(new_database_url)
    try:
        with engine.connect() as connection:
            quotes = connection.execute(text(QUOTE_COLUMNS)).all()
            vehicles = connection.execute(text(VEHICLE_COLUMNS)).all()
        # As the service wrote them: each quote's columns are its body's figures.
        assert [tuple(row) for row in quotes] == [
            (
                body["quote_id"],
                *quote_columns(body).values(),
                None,
            )
            for body in bodies
        ]
        assert [row.basis for row in quotes] == ["trips", "hours", "trips", "trips", "trips"]
        assert [row.pricing_basis for row in quotes] == [
            "mle",
            "mle",
            "mle",
            "posterior_mean",
            "posterior_mean",
        ]
        assert quotes[2].frequency is None  # exposure 0
        assert quotes[0].frequency == bodies[0]["expected_claims_per_year"] / 1200
        assert all(row.latest_n_trips == 2 for row in vehicles)
        command.downgrade(config, "0008")
        assert not {"basis", "frequency", "pricing_basis", "run_id"} & {
            c["name"] for c in inspect(engine).get_columns("quotes")
        }
        assert not {"latest_h0", "latest_fitted_at"} & {
            c["name"] for c in inspect(engine).get_columns("vehicles")
        }
        command.upgrade(config, "head")
        with engine.connect() as connection:
            assert connection.execute(text(QUOTE_COLUMNS)).all() == quotes
            assert connection.execute(text(VEHICLE_COLUMNS)).all() == vehicles
        indexes = {index["name"] for index in inspect(engine).get_indexes("quotes")}
        assert "ix_quotes_tenant_id_vehicle_pk_id" in indexes
    finally:
        engine.dispose()
    with TestClient(create_app(settings)) as service:
        listed = service.get("/v1/portfolio", headers=headers).json()
        assert listed["vehicles_quoted"] == 3
        assert listed["exposure_basis"] == "mixed"
        assert listed["new_vehicle_quotes"] == 1
