"""What a batch may hold and a tenant may queue: a log over the rows or decompressed bytes of a
batch fails its job with the limit in its report (nothing applied, no retry); an upload past
the tenant's queued uploads or bytes is a 429 `limit-exceeded` naming them, and leaves nothing
on disk."""

from __future__ import annotations

import gzip
import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.db.engine import make_engine, make_session_factory, make_write_engine
from app.main import create_app
from app.services import job_queue
from app.services.batches import process_job
from app.services.job_queue import JobRun, claim_job
from tests.app.conftest import TenantKey
from tests.app.test_batch_faults import fail_other_jobs

ROWS = 300
CSV = b"vehicle_id,trip_id,t_s,ttc_s\n" + b"".join(
    f"v,t,{0.1 * row:.1f},2.5\n".encode() for row in range(ROWS)
)


def parquet_log() -> bytes:
    sink = io.BytesIO()
    table = pa.table(
        {
            "vehicle_id": ["v"] * ROWS,
            "trip_id": ["t"] * ROWS,
            "t_s": [0.1 * row for row in range(ROWS)],
            "ttc_s": [2.5] * ROWS,
        }
    )
    pq.write_table(table, sink, row_group_size=100)
    return sink.getvalue()


@pytest.fixture
def sessions(
    database_url: str, client: TestClient
) -> Iterator[tuple[sessionmaker[Session], sessionmaker[Session]]]:
    engine = make_engine(database_url)
    try:
        yield make_session_factory(engine), make_session_factory(make_write_engine(engine))
    finally:
        engine.dispose()


@pytest.mark.parametrize(
    ("limit", "media", "encoding", "field"),
    [
        ({"batch_max_rows": 250}, "text/csv", None, "rows"),
        ({"batch_max_rows": 250}, "application/vnd.apache.parquet", None, "rows"),
        ({"batch_max_decompressed_bytes": 2048}, "text/csv", "gzip", "decompressed_bytes"),
        (
            {"batch_max_decompressed_bytes": 2048},
            "application/vnd.apache.parquet",
            None,
            "decompressed_bytes",
        ),
    ],
)
def test_a_log_over_a_batch_limit_fails_its_job_with_the_limit(
    client: TestClient,
    tenant: TenantKey,
    settings: Settings,
    sessions: tuple[sessionmaker[Session], sessionmaker[Session]],
    limit: dict[str, int],
    media: str,
    encoding: str | None,
    field: str,
) -> None:
    """300 rows against 250, or 3.8 KB (CSV, as it inflates) or 3.6 KB of columns (Parquet,
    by its metadata) against 2 KB: the job fails at once, as a bad file does, with `field`
    and `limit` in its report; nothing is applied."""
    read, write = sessions
    body = parquet_log() if media.endswith("parquet") else CSV
    headers = {**tenant.headers, "Content-Type": media}
    if encoding is not None:
        body, headers["Content-Encoding"] = gzip.compress(body), encoding
    job_id = client.post("/v1/batches", content=body, headers=headers).json()["job_id"]
    fail_other_jobs(write, job_id)
    limited = settings.model_copy(update=limit)
    claim = claim_job(read, write, limited)
    assert claim is not None
    process_job(write, claim, limited)
    job = client.get(f"/v1/batches/{job_id}", headers=tenant.headers).json()
    assert (job["status"], job["attempts"], job["failures"]) == ("failed", 1, 0)
    assert job["progress"]["trips_applied"] == 0
    reported = job["errors"][-1]
    assert (reported["field"], reported["limit"]) == (field, next(iter(limit.values())))
    assert "nothing was applied" in reported["reason"]
    assert client.get("/v1/vehicles/v/profile", headers=tenant.headers).status_code == 404


@pytest.fixture
def small_queue(
    settings: Settings,
    sessions: tuple[sessionmaker[Session], sessionmaker[Session]],
    tmp_path: Path,
) -> Iterator[TestClient]:
    """A service whose tenants may queue two uploads of 8 KB in all (no worker runs them:
    they are failed afterwards, their files gone with the test's directory)."""
    limited = settings.model_copy(
        update={
            "batch_max_queued_uploads": 2,
            "batch_max_queued_bytes": 8192,
            "batch_dir": str(tmp_path),
        }
    )
    with TestClient(create_app(limited), raise_server_exceptions=False) as http:
        yield http
    fail_other_jobs(sessions[1])


def post(http: TestClient, tenant: TenantKey, body: Any, **headers: str) -> Any:
    return http.post(
        "/v1/batches",
        content=body,
        headers={**tenant.headers, "Content-Type": "text/csv", **headers},
    )


def stored(http: TestClient) -> list[str]:
    return sorted(p.name for p in Path(http.app.state.settings.batch_dir).iterdir())  # type: ignore[attr-defined]


def assert_queue_full(response: Any, field: str, limit: int) -> None:
    assert response.status_code == 429, response.text
    assert response.headers["retry-after"] == "60"
    problem = response.json()
    assert problem["type"].endswith("/limit-exceeded")
    assert (problem["field"], problem["limit"]) == (field, limit)
    assert problem["errors"][0]["field"] == field


def test_a_tenant_at_its_queued_uploads_gets_a_429_until_one_has_finished(
    small_queue: TestClient,
    tenant: TenantKey,
    other_tenant: TenantKey,
    sessions: tuple[sessionmaker[Session], sessionmaker[Session]],
    settings: Settings,
) -> None:
    read, write = sessions
    first = post(
        small_queue, tenant, b"vehicle_id,trip_id,t_s\nv,t,0\n", **{"Idempotency-Key": "k"}
    )
    assert first.status_code == 202
    assert post(small_queue, tenant, b"vehicle_id,trip_id,t_s\nv,t,1\n").status_code == 202
    files = stored(small_queue)
    assert_queue_full(
        post(small_queue, tenant, b"vehicle_id,trip_id,t_s\nv,t,2\n"), "queued_uploads", 2
    )
    form = small_queue.post(
        "/v1/batches",
        files={"file": ("log.csv", b"vehicle_id,trip_id,t_s\n")},
        headers=tenant.headers,
    )
    assert_queue_full(form, "queued_uploads", 2)
    assert stored(small_queue) == files  # nothing of either stayed
    # The same key again is the job it made (a retry of a lost 202), full queue or not.
    again = post(
        small_queue, tenant, b"vehicle_id,trip_id,t_s\nv,t,0\n", **{"Idempotency-Key": "k"}
    )
    assert (again.status_code, again.json()["job_id"]) == (200, first.json()["job_id"])
    # Another tenant's queue is its own.
    assert post(small_queue, other_tenant, b"vehicle_id,trip_id,t_s\nv,t,0\n").status_code == 202
    # Once one of the tenant's jobs has finished, there is room again.
    fail_other_jobs(write, first.json()["job_id"])
    claim = claim_job(read, write, settings)
    assert claim is not None
    job_queue.finish(write, claim, JobRun(), failed=False)
    assert post(small_queue, tenant, b"vehicle_id,trip_id,t_s\nv,t,3\n").status_code == 202


def test_an_upload_past_the_tenants_queued_bytes_is_a_429_and_is_not_kept(
    small_queue: TestClient, tenant: TenantKey
) -> None:
    """5 KB queued of 8 KB: another 5 KB is refused before a byte is read when it says its
    length, and as soon as it goes past the room when it does not (chunked); neither is kept."""
    body = b"vehicle_id,trip_id,t_s\n" + b"v,t,0\n" * 850  # 5,123 bytes
    assert post(small_queue, tenant, body).status_code == 202
    files = stored(small_queue)
    assert_queue_full(post(small_queue, tenant, body), "queued_bytes", 8192)
    chunked = post(small_queue, tenant, iter([body[:2048], body[2048:4096], body[4096:]]))
    assert_queue_full(chunked, "queued_bytes", 8192)
    assert stored(small_queue) == files
    assert post(small_queue, tenant, body[:2048]).status_code == 202  # what fits is taken
