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
from tests.app.test_priors import MANUAL
from tests.app.test_quotes import QUOTE
from tests.app.test_state_counts import SPARSE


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


def test_state_counts_summed_in_the_pool_are_the_counts_summed_inline(
    client: TestClient, pooled: TestClient, database_url: str
) -> None:
    answers, problems = [], []
    for service in (client, pooled):
        tenant = new_tenant(database_url)
        made = service.post("/v1/vehicles/V-1/state-counts", json=SPARSE, headers=tenant.headers)
        assert made.status_code == 201, made.text
        answers.append(made.json()["profile"])
        bad = {**SPARSE, "transitions": [{"from": 0, "to": 99, "count": 1}]}
        refused = service.post("/v1/vehicles/V-2/state-counts", json=bad, headers=tenant.headers)
        assert refused.status_code == 422, refused.text
        problems.append(refused.json())
    assert answers[0]["alpha"] == answers[1]["alpha"]
    assert answers[0]["h0"] == answers[1]["h0"]
    assert problems[0] == problems[1]


def test_an_idempotency_key_replays_a_body_hashed_as_it_streamed(
    pooled: TestClient, tenant: TenantKey
) -> None:
    """Through the pool the body is hashed chunk by chunk: the same body replays, another one
    under the same key is refused."""
    headers = {**tenant.headers, "Idempotency-Key": "counts-once"}
    first = pooled.post("/v1/vehicles/V-1/state-counts", json=SPARSE, headers=headers)
    again = pooled.post("/v1/vehicles/V-1/state-counts", json=SPARSE, headers=headers)
    assert (first.status_code, again.status_code) == (201, 201)
    assert again.headers["Idempotent-Replayed"] == "true"
    other = {**SPARSE, "n_trips": 2}
    refused = pooled.post("/v1/vehicles/V-1/state-counts", json=other, headers=headers)
    assert refused.status_code == 422, refused.text
    assert refused.json()["errors"][0]["field"] == "Idempotency-Key"


SOLVE = {"alpha": 0.02, "beta": 0.34, "p0": 0.9, "p3": 0.01}
NEW_VEHICLE = {**QUOTE, "vehicle_id": "V-NEW", "new_vehicle": True}

#: (method, path, a good body, a bad one, the field the bad one's problem names): the routes
#: whose JSON body is parsed in the pool's process when it is large.
PARSED_IN_THE_POOL = [
    ("POST", "/v1/priors", MANUAL, {**MANUAL, "gamma": {"a": 0.01, "b": 7.0}}, "gamma.a"),
    ("PATCH", "/v1/tenant", {"model_family": "per_state"}, {"model_family": "x"}, "model_family"),
    ("POST", "/v1/model/solve", SOLVE, {**SOLVE, "alpha": 2}, "alpha"),
    ("POST", "/v1/quotes?dry_run=true", NEW_VEHICLE, {**NEW_VEHICLE, "currency": 1}, "currency"),
]


@pytest.mark.parametrize(("method", "path", "good", "bad", "field"), PARSED_IN_THE_POOL)
def test_a_body_parsed_in_the_pool_is_the_body_parsed_inline(
    client: TestClient,
    pooled: TestClient,
    database_url: str,
    method: str,
    path: str,
    good: dict[str, Any],
    bad: dict[str, Any],
    field: str,
) -> None:
    """The same answer (but for what is new in each: ids and times) and the same problem."""
    answers, problems = [], []
    for service in (client, pooled):
        tenant = new_tenant(database_url)
        made = service.post("/v1/priors", json={**MANUAL, "activate": True}, headers=tenant.headers)
        assert made.status_code == 201, made.text
        answer = service.request(method, path, json=good, headers=tenant.headers)
        assert answer.is_success, answer.text
        answers.append(_without_what_is_new(answer.json()))
        refused = service.request(method, path, json=bad, headers=tenant.headers)
        assert refused.status_code == 422, refused.text
        problems.append(refused.json())
    assert answers[0] == answers[1]
    assert problems[0] == problems[1]
    assert problems[0]["errors"][0]["field"] == field


def _without_what_is_new(body: dict[str, Any]) -> dict[str, Any]:
    """The answer without the ids, names and times each tenant makes anew (and a quote's band,
    whose draws are seeded by its prior's id)."""
    new = {"prior_id", "created_at", "name", "version", "active", "band"}
    return {name: value for name, value in body.items() if name not in new}


def test_a_prior_replays_by_its_body_hashed_as_it_streamed(
    pooled: TestClient, tenant: TenantKey
) -> None:
    headers = {**tenant.headers, "Idempotency-Key": "prior-once"}
    first = pooled.post("/v1/priors", json=MANUAL, headers=headers)
    again = pooled.post("/v1/priors", json=MANUAL, headers=headers)
    assert (first.status_code, again.status_code) == (201, 201)
    assert again.headers["Idempotent-Replayed"] == "true"
    assert again.json() == first.json()
    other = {**MANUAL, "activate": True}
    refused = pooled.post("/v1/priors", json=other, headers=headers)
    assert refused.status_code == 422, refused.text
    assert refused.json()["errors"][0]["field"] == "Idempotency-Key"
