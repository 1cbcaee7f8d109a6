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
