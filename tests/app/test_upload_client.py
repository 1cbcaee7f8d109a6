"""`riskpricing upload`: retries, one job per upload, polling errors, the timeout, exit codes.

Against the live server (a real uvicorn on the test database) with faults put in front of
it, or against a scripted `httpx.MockTransport`. Time is fake: the client's sleep moves a
clock, and in the live tests also runs the batch worker, as if the job ran meanwhile.
"""

from __future__ import annotations

import hashlib
import io
import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import select

from app import cli, upload_client
from app.config import Settings
from app.db.engine import make_engine, make_session_factory, make_write_engine
from app.db.tables import BatchJob, Tenant
from app.services.batches import process_job
from app.services.job_queue import claim_job
from app.upload_client import DEFAULT_TIMEOUT_S, ExitCode, RetryPolicy, upload_file
from tests.app.conftest import LiveServer, TenantKey, new_tenant
from tests.app.test_batches import as_csv, log_rows

FAST = RetryPolicy(attempts=4, base_s=0.5, cap_s=30.0)


class FakeTime:
    """A clock that moves only when slept on; `meanwhile` runs what happens as it sleeps."""

    def __init__(self, meanwhile: Callable[[], None] | None = None) -> None:
        self.now_s = 1000.0
        self.sleeps_s: list[float] = []
        self.meanwhile = meanwhile

    def clock(self) -> float:
        return self.now_s

    def sleep(self, seconds: float) -> None:
        self.sleeps_s.append(seconds)
        self.now_s += seconds
        if self.meanwhile is not None:
            self.meanwhile()


class Faulty(httpx.BaseTransport):
    """The real transport to the live server with scripted faults before it, per method:

    - "connect": the request fails to connect (nothing reaches the server);
    - "cut": the connection breaks after two blocks of the body (nothing is stored);
    - "503" / "502": the request reaches the server, whose answer is lost and replaced.
    """

    def __init__(self, **faults: list[str]) -> None:
        self.inner = httpx.HTTPTransport()
        self.faults = faults
        self.tried: list[str] = []
        self.delivered: list[tuple[str, str | None, str]] = []
        """Requests that reached the server: method, Idempotency-Key, SHA-256 of the body."""

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        self.tried.append(request.method)
        pending = self.faults.get(request.method) or []
        fault = pending.pop(0) if pending else None
        if fault == "connect":
            raise httpx.ConnectError("connection refused (scripted)", request=request)
        if fault == "cut":
            assert isinstance(request.stream, httpx.SyncByteStream)
            blocks = iter(request.stream)
            next(blocks), next(blocks)
            raise httpx.WriteError("connection reset (scripted)", request=request)
        digest = hashlib.sha256(request.read()).hexdigest()
        self.delivered.append((request.method, request.headers.get("Idempotency-Key"), digest))
        response = self.inner.handle_request(request)
        if fault in ("503", "502"):
            response.read()
            response.close()
            code = int(fault)
            lost = {"title": httpx.codes.get_reason_phrase(code), "detail": "the answer was lost"}
            return httpx.Response(code, json=lost)
        return response

    def close(self) -> None:
        self.inner.close()


@pytest.fixture
def run_jobs(settings: Settings) -> Iterator[Callable[[], None]]:
    """Run every queued job to its end, as the service's worker would (the live server runs
    none, so a job moves only when a test's sleep calls this)."""
    engine = make_engine(settings.database_url)
    read, write = make_session_factory(engine), make_session_factory(make_write_engine(engine))

    def run() -> None:
        while (claim := claim_job(read, write, settings)) is not None:
            process_job(write, claim, settings)

    yield run
    engine.dispose()


@pytest.fixture
def trip_log(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[Path, int]:
    """A CSV trip log streamed in about 20 blocks, and how many trips it has."""
    rows, expected = log_rows(seed=171)
    path = tmp_path / "fleet.csv"
    path.write_bytes(as_csv(rows))
    monkeypatch.setattr(upload_client, "CHUNK_BYTES", path.stat().st_size // 20 + 1)
    return path, len(expected)


def jobs_of(database_url: str, tenant: TenantKey) -> list[tuple[str, str | None]]:
    """The tenant's batch jobs in the service's table: job id and Idempotency-Key."""
    engine = make_engine(database_url)
    try:
        with make_session_factory(engine)() as session:
            rows = session.execute(
                select(BatchJob.job_id, BatchJob.idempotency_key)
                .join(Tenant, Tenant.id == BatchJob.tenant_id)
                .where(Tenant.name == tenant.name)
            ).all()
    finally:
        engine.dispose()
    return [(job_id, key) for job_id, key in rows]


def sha256_of(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_output_that_is_not_a_terminal_is_plain_lines(
    live_server: LiveServer, run_jobs: Callable[[], None], trip_log: tuple[Path, int]
) -> None:
    path, trips = trip_log
    tenant = new_tenant(live_server.database_url)
    out, time = io.StringIO(), FakeTime(run_jobs)
    code = upload_file(
        path, url=live_server.url, key=tenant.key, out=out, sleep=time.sleep, clock=time.clock
    )
    text = out.getvalue()
    assert code == ExitCode.SUCCEEDED, text
    assert "\r" not in text
    assert "\x1b" not in text
    lines = text.splitlines()
    uploading = [line for line in lines if line.startswith("uploading")]
    # About 20 blocks, one line per tenth.
    assert [line.split()[1] for line in uploading] == [f"{10 * n}%" for n in range(11)]
    assert lines[-1].startswith("job b_")
    assert f"{trips} trips applied" in lines[-1]
    assert "succeeded  100%" in text


@pytest.mark.parametrize("given_key", [None, "fleet-2026-12"])
def test_an_answer_lost_to_a_503_is_retried_and_makes_one_job(
    live_server: LiveServer,
    run_jobs: Callable[[], None],
    trip_log: tuple[Path, int],
    given_key: str | None,
) -> None:
    """The first upload reaches the service, which makes the job; its answer is replaced by a
    503. The retry, with the same key and the whole file again, gets that job back."""
    path, trips = trip_log
    tenant = new_tenant(live_server.database_url)
    faulty = Faulty(POST=["503"])
    out, time = io.StringIO(), FakeTime(run_jobs)
    code = upload_file(
        path,
        url=live_server.url,
        key=tenant.key,
        idempotency_key=given_key,
        out=out,
        retry=FAST,
        sleep=time.sleep,
        clock=time.clock,
        transport=faulty,
    )
    text = out.getvalue()
    assert code == ExitCode.SUCCEEDED, text
    posts = [sent for sent in faulty.delivered if sent[0] == "POST"]
    assert len(posts) == 2
    (_, first_key, first_body), (_, second_key, second_body) = posts
    assert first_key is not None
    assert first_key == second_key
    assert first_key == given_key if given_key else first_key.startswith("riskpricing-upload-")
    assert first_body == second_body == sha256_of(path)
    # One job, in the service's own table, and it is the one the summary names.
    [(job_id, stored_key)] = jobs_of(live_server.database_url, tenant)
    assert stored_key == first_key
    assert text.splitlines()[-1].startswith(f"job {job_id} succeeded:")
    assert f"{trips} trips applied" in text
    assert (
        "POST /v1/batches: 503 Service Unavailable: the answer was lost; "
        f"retry 1 of {FAST.attempts - 1}"
    ) in text
    assert f"job {job_id} found for this key" in text
    assert 0.25 <= time.sleeps_s[0] <= 0.5  # the first backoff, before any poll


def test_connection_errors_are_retried_and_the_file_sent_again_from_its_start(
    live_server: LiveServer, run_jobs: Callable[[], None], trip_log: tuple[Path, int]
) -> None:
    path, _ = trip_log
    tenant = new_tenant(live_server.database_url)
    faulty = Faulty(POST=["connect", "cut"], GET=["connect", "502"])
    out, time = io.StringIO(), FakeTime(run_jobs)
    code = upload_file(
        path,
        url=live_server.url,
        key=tenant.key,
        out=out,
        retry=FAST,
        sleep=time.sleep,
        clock=time.clock,
        transport=faulty,
    )
    text = out.getvalue()
    assert code == ExitCode.SUCCEEDED, text
    assert faulty.tried[:3] == ["POST", "POST", "POST"]
    [(_, _, body)] = [sent for sent in faulty.delivered if sent[0] == "POST"]
    assert body == sha256_of(path)
    assert len(jobs_of(live_server.database_url, tenant)) == 1
    assert "ConnectError: connection refused (scripted); retry 1" in text
    assert "WriteError: connection reset (scripted); retry 2" in text
    assert "GET /v1/batches/b_" in text
    assert "502 Bad Gateway: the answer was lost; retry 2" in text
    # Backoff: 0.5, 1 (each at least half of that), then the poll, then 0.5, 1 again.
    uploads_backoff = time.sleeps_s[:2]
    assert 0.25 <= uploads_backoff[0] <= 0.5 <= uploads_backoff[1] <= 1.0


def test_a_401_is_not_retried_and_prints_the_services_detail(
    live_server: LiveServer, trip_log: tuple[Path, int]
) -> None:
    path, _ = trip_log
    faulty = Faulty()
    out, time = io.StringIO(), FakeTime()
    code = upload_file(
        path,
        url=live_server.url,
        key="rpk_not-a-key-of-this-service",
        out=out,
        retry=FAST,
        sleep=time.sleep,
        clock=time.clock,
        transport=faulty,
    )
    text = out.getvalue()
    assert code == ExitCode.REQUEST_FAILED
    assert faulty.tried == ["POST"]
    assert time.sleeps_s == []
    assert "POST /v1/batches: 401 Missing or unknown API key: unknown or revoked API key" in text
    assert "--idempotency-key riskpricing-upload-" in text


def job_json(status: str, *, job_id: str = "b_scripted", rows: int = 0) -> dict[str, Any]:
    return {
        "job_id": job_id,
        "status": status,
        "file_format": "csv",
        "compressed": False,
        "strict": False,
        "size_bytes": 100,
        "content_sha256": "0" * 64,
        "attempts": 0 if status == "queued" else 1,
        "failures": 0,
        "crashes": 0,
        "created_at": "2026-12-14T08:00:00Z",
        "started_at": None,
        "finished_at": None,
        "progress": {
            "bytes_read": 100 if status == "succeeded" else 0,
            "rows_read": rows,
            "trips_seen": 0,
            "trips_failed": 0,
            "trips_applied": 0,
            "trips_duplicate": 0,
            "vehicles_done": 0,
            "errors": 0,
            "read_s": 0.0,
            "apply_s": 0.0,
        },
        "errors": [],
    }


class Scripted:
    """A MockTransport handler: the POST answers `posted`; the GETs answer `polled` in turn
    (the last one from then on)."""

    def __init__(self, posted: list[httpx.Response], polled: list[httpx.Response]) -> None:
        self.posted = posted
        self.polled = polled
        self.requests: list[httpx.Request] = []

    def __call__(self, request: httpx.Request) -> httpx.Response:
        request.read()
        self.requests.append(request)
        if len(self.requests) > 10_000:
            raise AssertionError("still polling after 10,000 requests")
        answers = self.posted if request.method == "POST" else self.polled
        return answers.pop(0) if len(answers) > 1 else answers[0]

    def count(self, method: str) -> int:
        return sum(1 for request in self.requests if request.method == method)


def problem(status: int, detail: str) -> httpx.Response:
    body = {"type": "x", "title": "Not found", "status": status, "detail": detail, "errors": []}
    return httpx.Response(status, content=json.dumps(body).encode())


def run_scripted(
    tmp_path: Path, script: Scripted, **options: Any
) -> tuple[ExitCode, str, FakeTime]:
    log = tmp_path / "log.csv"
    log.write_bytes(b"vehicle_id,trip_id,t_s,ttc_s\nv,t,0,\n")
    out, time = io.StringIO(), FakeTime()
    code = upload_file(
        log,
        url="http://service.test",
        key="rpk_test",
        out=out,
        retry=FAST,
        sleep=time.sleep,
        clock=time.clock,
        transport=httpx.MockTransport(script),
        **options,
    )
    return code, out.getvalue(), time


def test_a_4xx_while_polling_is_not_retried(tmp_path: Path) -> None:
    script = Scripted(
        [httpx.Response(202, json=job_json("queued"))],
        [problem(404, "batch job 'b_scripted' not found")],
    )
    code, text, time = run_scripted(tmp_path, script, poll_s=2.0)
    assert code == ExitCode.REQUEST_FAILED
    assert script.count("GET") == 1
    assert time.sleeps_s == [2.0]  # the poll's wait, no backoff
    assert "GET /v1/batches/b_scripted: 404 Not found: batch job 'b_scripted' not found" in text
    assert "job b_scripted goes on: http://service.test/v1/batches/b_scripted" in text


def test_waiting_past_the_timeout_exits_with_the_job_id(tmp_path: Path) -> None:
    script = Scripted(
        [httpx.Response(202, json=job_json("queued"))],
        [httpx.Response(200, json=job_json("running", rows=5))],
    )
    code, text, time = run_scripted(tmp_path, script, timeout_s=10.0, poll_s=3.0)
    assert code == ExitCode.TIMED_OUT
    assert sum(time.sleeps_s) == pytest.approx(10.0)
    assert time.sleeps_s == [3.0, 3.0, 3.0, 1.0]
    assert script.count("GET") == 4
    assert text.splitlines()[-1] == (
        "riskpricing upload: job b_scripted still running after 10 s (--timeout); it goes on: "
        "http://service.test/v1/batches/b_scripted"
    )


def test_no_timeout_waits_for_the_end(tmp_path: Path) -> None:
    script = Scripted(
        [httpx.Response(202, json=job_json("queued"))],
        [httpx.Response(200, json=job_json("running"))] * 500
        + [httpx.Response(200, json=job_json("succeeded", rows=1))],
    )
    code, text, _ = run_scripted(tmp_path, script, timeout_s=None, poll_s=3600.0)
    assert code == ExitCode.SUCCEEDED, text
    assert script.count("GET") == 501


def test_a_failed_job_exits_1(tmp_path: Path) -> None:
    script = Scripted(
        [httpx.Response(202, json=job_json("queued"))],
        [httpx.Response(200, json=job_json("failed"))],
    )
    code, text, _ = run_scripted(tmp_path, script)
    assert code == ExitCode.JOB_FAILED
    assert text.splitlines()[-1].startswith("job b_scripted failed:")


def test_a_job_with_failed_trips_exits_5_and_prints_its_errors_as_json(tmp_path: Path) -> None:
    """The job succeeded, but a trip had a bad row: not a clean success (exit 5), and each
    error is printed as the JSON object the service reports, not as a Python dict."""
    error = {"line": 3, "vehicle_id": "v", "trip_id": "t", "field": "t_s", "reason": "décroît"}
    done = job_json("succeeded", rows=2)
    done["progress"]["trips_failed"] = 1
    done["errors"] = [error]
    script = Scripted(
        [httpx.Response(202, json=job_json("queued"))], [httpx.Response(200, json=done)]
    )
    code, text, _ = run_scripted(tmp_path, script)
    assert (code, int(code)) == (ExitCode.TRIPS_FAILED, 5)
    assert json.loads(text.splitlines()[-1]) == error


def test_a_job_applying_its_trips_shows_how_many_are_applied_not_100_percent(
    tmp_path: Path,
) -> None:
    """Its file is read (bytes_read at the end, read_s set): the bar is then its trips,
    here 40 of 100 applied, not the file's 100%."""
    applying = job_json("running", rows=1000)
    applying["progress"].update(bytes_read=100, read_s=1.5, trips_seen=100, trips_applied=40)
    script = Scripted(
        [httpx.Response(202, json=job_json("queued"))],
        [httpx.Response(200, json=applying), httpx.Response(200, json=job_json("succeeded"))],
    )
    code, text, _ = run_scripted(tmp_path, script)
    assert code == ExitCode.SUCCEEDED, text
    assert any(line.startswith("applying    40%") for line in text.splitlines()), text
    assert not any(line.startswith("running    100%") for line in text.splitlines()), text


def test_retries_are_bounded_and_back_off(tmp_path: Path) -> None:
    script = Scripted([httpx.Response(503, text="down for maintenance")], [])
    code, text, time = run_scripted(tmp_path, script)
    assert code == ExitCode.REQUEST_FAILED
    assert script.count("POST") == FAST.attempts
    keys = {request.headers["Idempotency-Key"] for request in script.requests}
    assert len(keys) == 1
    bodies = {request.content for request in script.requests}
    assert bodies == {b"vehicle_id,trip_id,t_s,ttc_s\nv,t,0,\n"}
    # Before retry n: between half and all of 0.5 * 2**(n - 1).
    assert len(time.sleeps_s) == FAST.attempts - 1
    for retry, slept in enumerate(time.sleeps_s, start=1):
        assert 0.25 * 2 ** (retry - 1) <= slept <= 0.5 * 2 ** (retry - 1)
    assert (
        f"503 Service Unavailable: down for maintenance ({FAST.attempts} attempts, giving up)"
    ) in text
    assert f"--idempotency-key {keys.pop()} makes another try return the job" in text


def test_the_backoff_doubles_up_to_its_cap_with_jitter_between_half_and_all() -> None:
    policy = RetryPolicy(attempts=10, base_s=0.5, cap_s=4.0)
    assert [policy.delay_s(n, 0.0) for n in range(1, 7)] == [0.25, 0.5, 1.0, 2.0, 2.0, 2.0]
    assert policy.delay_s(3, 0.999) == pytest.approx(2.0, abs=0.01)
    with pytest.raises(ValueError, match="attempts must be at least 1, got 0"):
        RetryPolicy(attempts=0)
    with pytest.raises(ValueError, match=r"got 5\.0 and 1\.0"):
        RetryPolicy(base_s=5.0, cap_s=1.0)
    with pytest.raises(ValueError, match="retry counts from 1, got 0"):
        policy.delay_s(0, 0.5)


def test_misuse_exits_2_before_anything_is_sent(tmp_path: Path) -> None:
    out = io.StringIO()
    assert upload_file(tmp_path / "log.pdf", url="http://x", key="k", out=out) == ExitCode.USAGE
    missing = tmp_path / "missing.csv"
    assert upload_file(missing, url="http://x", key="k", out=out) == ExitCode.USAGE
    assert upload_file(missing, url="http://x", key=None, out=out) == ExitCode.USAGE
    assert "missing.csv: No such file or directory" in out.getvalue()


def test_the_command_passes_its_timeout(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    seen: list[float | None] = []

    def fake_upload(path: Path, **options: Any) -> int:
        seen.append(options["timeout_s"])
        return 0

    monkeypatch.setattr(upload_client, "upload_file", fake_upload)
    for extra in ([], ["--timeout", "90"], ["--timeout", "0"]):
        assert cli.main(["upload", "log.csv", "--key", "k", *extra]) == 0
    assert seen == [DEFAULT_TIMEOUT_S, 90.0, None]
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["upload", "log.csv", "--timeout", "-1"])
    assert exit_info.value.code == 2
    assert "'-1' is not a number of seconds >= 0" in capsys.readouterr().err


def test_a_full_queue_is_waited_for_as_its_retry_after_says(tmp_path: Path) -> None:
    """A 429 (the tenant's queue of uploads at its limit) is tried again after its
    Retry-After, which is longer than the backoff; the job it then makes is followed."""
    full = httpx.Response(
        429,
        headers={"Retry-After": "60"},
        content=json.dumps(
            {
                "type": "limit-exceeded",
                "title": "Limit exceeded",
                "status": 429,
                "detail": "the tenant has 1000 uploads queued",
                "errors": [],
            }
        ).encode(),
    )
    script = Scripted(
        [full, full, httpx.Response(202, json=job_json("queued"))],
        [httpx.Response(200, json=job_json("succeeded"))],
    )
    code, text, time = run_scripted(tmp_path, script)
    assert code == ExitCode.SUCCEEDED, text
    assert script.count("POST") == 3
    assert time.sleeps_s[:2] == [60.0, 60.0]
    assert "429 Limit exceeded: the tenant has 1000 uploads queued; retry 1" in text
