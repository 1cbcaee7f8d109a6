"""Large trips are counted in another process and answered exactly as inline ones: the same
figures, the same problems (the errors cross the process whole)."""

from __future__ import annotations

import pickle
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.config import Settings
from app.errors import InvalidInputError, LimitExceededError, PayloadTooLargeError
from app.main import create_app
from models import InvalidParameterError, InvalidTelemetryError
from tests.app.conftest import TenantKey, new_tenant


@pytest.mark.parametrize(
    "error",
    [
        InvalidInputError("frames.t_s: bad", []),
        LimitExceededError("frames", 10, "frames: too many"),
        PayloadTooLargeError("too large", limit=5),
        InvalidTelemetryError("t_s", 3, "not increasing"),
        InvalidParameterError("alpha", 2.0, "must be in [0, 1]"),
    ],
)
def test_errors_pickle_with_every_field(error: Exception) -> None:
    again = pickle.loads(pickle.dumps(error))
    assert type(again) is type(error)
    assert again.args == error.args
    assert vars(again) == vars(error)


MAX_FRAMES = 1_000


@pytest.fixture
def pooled(database_url: str, tmp_path: Path, client: TestClient) -> Iterator[TestClient]:
    """The service with every trip body counted in its CPU process."""
    settings = Settings(
        database_url=database_url,
        run_batch_worker=False,
        batch_dir=str(tmp_path),
        bootstrap_api_key="bootstrap-test-key-0123456789abcdef",
        inline_body_bytes=0,
        max_frames_per_trip=MAX_FRAMES,
    )
    with TestClient(create_app(settings), raise_server_exceptions=False) as pooled_client:
        yield pooled_client


TRIP: dict[str, Any] = {
    "trip_id": "t-1",
    "density_veh_per_km": 22,
    "frames": {
        "t_s": [0, 0.0667, 0.1333, 0.2, 0.2667, 0.3333, 0.4, 0.4667],
        "ttc_s": [None, None, 2.3, 2.1, 2.1, 1.9, 2.1, None],
    },
}


def test_a_trip_counted_in_the_pool_is_the_trip_counted_inline(
    client: TestClient, pooled: TestClient, database_url: str
) -> None:
    answers = []
    for service in (client, pooled):
        tenant: TenantKey = new_tenant(database_url)
        answer = service.post("/v1/vehicles/V-1/trips", json=TRIP, headers=tenant.headers)
        assert answer.status_code == 201, answer.text
        body = answer.json()
        answers.append((body["trip"], body["profile"]["alpha"], body["profile"]["h0"]))
    assert answers[0] == answers[1]


@pytest.mark.parametrize(
    ("frames", "field"),
    [
        ({"t_s": [0.0, 0.1, 0.1], "ttc_s": [None, 2.0, 1.0]}, "frames.t_s"),
        ({"t_s": [0.0, "soon"], "ttc_s": [None, 2.0]}, "frames.t_s"),
    ],
)
def test_a_bad_trip_counted_in_the_pool_is_the_same_problem(
    client: TestClient, pooled: TestClient, database_url: str, frames: Any, field: str
) -> None:
    problems = []
    for service in (client, pooled):
        tenant = new_tenant(database_url)
        answer = service.post(
            "/v1/vehicles/V-1/trips", json={**TRIP, "frames": frames}, headers=tenant.headers
        )
        assert answer.status_code == 422, answer.text
        problems.append(answer.json())
    assert problems[0] == problems[1]
    assert problems[0]["errors"][0]["field"] == field


@pytest.mark.parametrize(
    "frames",
    [[None] * (MAX_FRAMES + 1), {"t_s": [None] * (MAX_FRAMES + 1), "ttc_s": "not a column"}],
)
def test_a_trip_over_the_frame_limit_is_refused_before_its_frames_are_read(
    pooled: TestClient, tenant: TenantKey, frames: Any
) -> None:
    """Frames are counted first: the frames here are not valid at all, and the answer is the
    limit, not a frame's error."""
    answer = pooled.post(
        "/v1/vehicles/V-1/trips", json={**TRIP, "frames": frames}, headers=tenant.headers
    )
    assert answer.status_code == 422, answer.text
    problem = answer.json()
    assert problem["type"].endswith("/limit-exceeded")
    assert (problem["field"], problem["limit"]) == ("frames", MAX_FRAMES)
