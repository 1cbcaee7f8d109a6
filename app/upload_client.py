"""`riskpricing upload FILE`: send a trip log as a batch and follow the job to its end.

The file is streamed, never read whole; progress is shown as `app.upload_progress` says (bars
on a terminal, plain lines elsewhere). What happens when something fails:

- The upload (`POST /v1/batches`) and each poll (`GET /v1/batches/{id}`) are tried again after
  a connection error, a timeout, a 5xx or a 429 (the tenant's queue of uploads is full),
  `RetryPolicy.attempts` times in all, waiting longer each time (`RetryPolicy.delay_s`), or
  the answer's Retry-After where that is longer. Any other answer is final: a 4xx is printed
  with the server's problem detail and not tried again.
- Every attempt of the upload sends the same Idempotency-Key (`--idempotency-key`, or one made
  once per invocation) and re-opens the file, streaming it from its first byte. The server
  answers a key it knows with the job it made for it (same file, by SHA-256), so an upload
  whose answer was lost does not become a second job. What that costs: a large file whose
  attempt failed is sent again whole.
- Waiting for the job ends after `timeout_s` (`--timeout`, a day by default) with the job's
  id: the job goes on on the server and can be looked up later. A poll that is being retried
  when the time is up finishes its retries first.

The exit status is an `ExitCode`: 0 only when the job succeeded with every trip, 5 when it
succeeded but some trips failed (bad rows: their trips were left out).
"""

from __future__ import annotations

import json
import random
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from typing import TextIO

import httpx
import pydantic

from app.schemas.batches import MEDIA_TYPES, BatchJobOut
from app.upload_progress import UploadProgress, progress_for

CHUNK_BYTES = 1 << 20
DEFAULT_TIMEOUT_S = 24 * 3600.0
"""How long to wait for the job by default (`--timeout`): a day."""

UPLOAD_TIMEOUT = httpx.Timeout(60.0, read=600.0)  # the answer comes after the file is fsynced
POLL_TIMEOUT = httpx.Timeout(30.0)
RETRIED = (httpx.TimeoutException, httpx.NetworkError, httpx.RemoteProtocolError)
"""Connection errors worth another attempt (not, say, a URL without a scheme)."""


class ExitCode(IntEnum):
    """`riskpricing upload`'s exit status."""

    SUCCEEDED = 0
    """The job ran to its end and succeeded."""
    JOB_FAILED = 1
    """The job ran to its end and failed (its errors are printed)."""
    USAGE = 2
    """No key, an unknown file type, or a file that cannot be read: nothing was sent."""
    REQUEST_FAILED = 3
    """The service refused a request (4xx, its detail printed) or stayed out of reach
    (connection errors or 5xx) through every retry."""
    TIMED_OUT = 4
    """The job was still queued or running at `--timeout`; its id is printed."""
    TRIPS_FAILED = 5
    """The job succeeded but some of its trips failed (bad rows, printed): they were left
    out, the other trips applied."""
    INTERRUPTED = 130
    """Stopped by Ctrl-C; the job, if created, goes on (its id is printed)."""


@dataclass(frozen=True)
class RetryPolicy:
    """How a request that met a connection error, a 5xx or a 429 is tried again.

    Exponential backoff with equal jitter: before retry n (1, 2, ...) wait between half and
    all of `min(cap_s, base_s * 2**(n - 1))`, so that clients that failed together do not
    come back together. The defaults wait 0.5, 1, 2, ... 30 s: seven retries, 61.5 s at most
    (31 s at least), the time a service takes to restart.
    """

    attempts: int = 8
    """Tries in all, the first included."""
    base_s: float = 0.5
    """The wait before the first retry, at most."""
    cap_s: float = 30.0
    """The longest wait."""

    def __post_init__(self) -> None:
        if self.attempts < 1:
            raise ValueError(f"attempts must be at least 1, got {self.attempts}")
        if not 0 <= self.base_s <= self.cap_s:
            raise ValueError(f"need 0 <= base_s <= cap_s, got {self.base_s} and {self.cap_s}")

    def delay_s(self, retry: int, draw: float) -> float:
        """The wait before retry number `retry` (from 1), with `draw` uniform in [0, 1)."""
        if retry < 1:
            raise ValueError(f"retry counts from 1, got {retry}")
        ceiling = min(self.cap_s, self.base_s * 2.0 ** (retry - 1))
        return ceiling * (0.5 + draw / 2)


DEFAULT_RETRY = RetryPolicy()


class _RequestFailedError(Exception):
    """A request refused, or out of reach through its retries; the message says which."""


@dataclass
class _Requests:
    """Sends requests with the retry policy, reporting each retry as a note."""

    client: httpx.Client
    retry: RetryPolicy
    sleep: Callable[[float], None]
    progress: UploadProgress

    def send(self, what: str, build: Callable[[], httpx.Request]) -> httpx.Response:
        """The first answer, other than a 5xx or a 429, to a request that `build` makes anew
        for each attempt. A retry waits the backoff's delay, or the answer's Retry-After
        (seconds) where that is longer: a 429 says when the tenant's queue has room."""
        for attempt in range(1, self.retry.attempts + 1):
            retry_after_s = 0.0
            try:
                response = self.client.send(build())
            except RETRIED as exc:
                reason = f"{type(exc).__name__}: {exc}"
            except httpx.TransportError as exc:  # no use trying again: a bad URL, say
                raise _RequestFailedError(f"{what}: {type(exc).__name__}: {exc}") from exc
            else:
                if response.status_code < 500 and response.status_code != 429:
                    return response
                reason = _status_line(response)
                retry_after_s = _retry_after_s(response)
            if attempt == self.retry.attempts:
                raise _RequestFailedError(f"{what}: {reason} ({attempt} attempts, giving up)")
            delay_s = max(self.retry.delay_s(attempt, random.random()), retry_after_s)
            self.progress.note(
                f"riskpricing upload: {what}: {reason}; retry {attempt} of "
                f"{self.retry.attempts - 1} in {delay_s:.1f} s"
            )
            self.sleep(delay_s)
        raise AssertionError("unreachable: the last attempt returns or raises")


def _retry_after_s(response: httpx.Response) -> float:
    """The answer's Retry-After in seconds (0 without one, or with an HTTP date, which the
    service never sends). ASCII digits only: `str.isdigit` also takes '¹', which float()
    refuses."""
    value = response.headers.get("Retry-After", "")
    return float(value) if value.isascii() and value.isdigit() else 0.0


def _problem(response: httpx.Response) -> dict[str, object] | None:
    """The answer's RFC 9457 problem document, if it is one."""
    try:
        problem = response.json()
    except ValueError:
        return None
    return problem if isinstance(problem, dict) and "detail" in problem else None


def _status_line(response: httpx.Response) -> str:
    """`401 Missing or unknown API key: unknown or revoked API key`, or the start of the body."""
    problem = _problem(response)
    if problem is None:
        text = " ".join(response.text.split())[:200]
        return f"{response.status_code} {response.reason_phrase}" + (f": {text}" if text else "")
    return f"{response.status_code} {problem.get('title') or response.reason_phrase}: " + str(
        problem["detail"]
    )


def _refusal(what: str, response: httpx.Response) -> str:
    """A 4xx (or another unexpected answer) as one message, with the fields it names."""
    lines = [f"{what}: {_status_line(response)}"]
    errors = (_problem(response) or {}).get("errors")
    for issue in errors if isinstance(errors, list) else []:
        if isinstance(issue, dict):
            lines.append(f"  {issue.get('field')}: {issue.get('detail')}")
    return "\n".join(lines)


def _job_of(what: str, response: httpx.Response, expected: tuple[int, ...]) -> BatchJobOut:
    if response.status_code not in expected:
        raise _RequestFailedError(_refusal(what, response))
    try:
        return BatchJobOut.model_validate_json(response.content)
    except pydantic.ValidationError as exc:
        raise _RequestFailedError(f"{what}: not a batch job: {exc}") from exc


def upload_file(
    path: Path,
    *,
    url: str,
    key: str | None,
    strict: bool = False,
    idempotency_key: str | None = None,
    timeout_s: float | None = DEFAULT_TIMEOUT_S,
    out: TextIO = sys.stderr,
    poll_s: float = 1.0,
    retry: RetryPolicy = DEFAULT_RETRY,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
    transport: httpx.BaseTransport | None = None,
) -> ExitCode:
    """Upload `path` to the service at `url` and wait for its job, at most `timeout_s` (None:
    as long as it takes). `sleep`, `clock` and `transport` are the real ones but in tests."""
    if not key:
        print("riskpricing upload: give --key or set RISKPRICING_API_KEY", file=out)
        return ExitCode.USAGE
    name = path.name.lower()
    media = MEDIA_TYPES.get(Path(name.removesuffix(".gz")).suffix)
    if media is None:
        print(f"riskpricing upload: {path.name}: not .csv, .ndjson, .jsonl or .parquet", file=out)
        return ExitCode.USAGE
    try:
        size = path.stat().st_size
    except OSError as exc:
        print(f"riskpricing upload: {path}: {exc.strerror or exc}", file=out)
        return ExitCode.USAGE
    idempotency_key = idempotency_key or f"riskpricing-upload-{uuid.uuid4()}"
    headers = {
        "Content-Type": media,
        "Content-Length": str(size),
        "Idempotency-Key": idempotency_key,
    }
    if name.endswith(".gz"):
        headers["Content-Encoding"] = "gzip"
    progress = progress_for(out, clock=clock)

    def body() -> Iterator[bytes]:
        """The file from its first byte: each attempt opens it again."""
        sent = 0
        progress.upload(sent, size)
        with path.open("rb") as file:
            while chunk := file.read(CHUNK_BYTES):
                sent += len(chunk)
                progress.upload(sent, size)
                yield chunk

    def fail(*lines: str) -> None:
        progress.close()
        for line in lines:
            print(f"riskpricing upload: {line}", file=out)

    job: BatchJobOut | None = None
    try:
        with httpx.Client(
            base_url=url, headers={"Authorization": f"Bearer {key}"}, transport=transport
        ) as client:
            requests = _Requests(client, retry, sleep, progress)
            try:
                response = requests.send(
                    "POST /v1/batches",
                    lambda: client.build_request(
                        "POST",
                        "/v1/batches",
                        content=body(),
                        headers=headers,
                        params={"strict": "true"} if strict else None,
                        timeout=UPLOAD_TIMEOUT,
                    ),
                )
                job = _job_of("POST /v1/batches", response, (200, 202))
            except _RequestFailedError as exc:
                fail(str(exc), _same_key(idempotency_key))
                return ExitCode.REQUEST_FAILED
            made = "created" if response.status_code == 202 else "found for this key"
            progress.note(f"job {job.job_id} {made} (Idempotency-Key {idempotency_key})")
            try:
                job = _wait(job, requests, progress, timeout_s, poll_s, sleep, clock)
            except _TimedOutError as exc:
                fail(
                    f"job {exc.job.job_id} still {exc.job.status} after {timeout_s:g} s "
                    f"(--timeout); it goes on: {url}/v1/batches/{exc.job.job_id}"
                )
                return ExitCode.TIMED_OUT
            except _RequestFailedError as exc:
                fail(str(exc), f"job {job.job_id} goes on: {url}/v1/batches/{job.job_id}")
                return ExitCode.REQUEST_FAILED
            done = job.size_bytes if job.status == "succeeded" else job.progress["bytes_read"]
            progress.job(job.status, done, job.size_bytes, _rows(job))
    except KeyboardInterrupt:
        if job is None:
            fail("interrupted", _same_key(idempotency_key))
        else:
            fail(f"interrupted; job {job.job_id} goes on: {url}/v1/batches/{job.job_id}")
        return ExitCode.INTERRUPTED
    finally:
        progress.close()  # whatever happened: no bar is left drawing
    _print_summary(job, out)
    if job.status != "succeeded":
        return ExitCode.JOB_FAILED
    return ExitCode.TRIPS_FAILED if job.progress["trips_failed"] else ExitCode.SUCCEEDED


def _same_key(idempotency_key: str) -> str:
    return (
        f"--idempotency-key {idempotency_key} makes another try return the job of this one, "
        "if the service made it"
    )


class _TimedOutError(Exception):
    """The job was still queued or running when the time to wait for it was up."""

    def __init__(self, job: BatchJobOut) -> None:
        super().__init__(job.job_id)
        self.job = job


def _wait(
    job: BatchJobOut,
    requests: _Requests,
    progress: UploadProgress,
    timeout_s: float | None,
    poll_s: float,
    sleep: Callable[[float], None],
    clock: Callable[[], float],
) -> BatchJobOut:
    """Poll the job until it has ended, at most `timeout_s` (then `_TimedOutError`)."""
    path = f"/v1/batches/{job.job_id}"
    deadline_s = None if timeout_s is None else clock() + timeout_s
    while job.status in ("queued", "running"):
        progress.job(_phase(job), *_share(job), _rows(job))
        remaining_s = poll_s if deadline_s is None else deadline_s - clock()
        if remaining_s <= 0:
            raise _TimedOutError(job)
        sleep(min(poll_s, remaining_s))
        response = requests.send(
            f"GET {path}",
            lambda: requests.client.build_request("GET", path, timeout=POLL_TIMEOUT),
        )
        job = _job_of(f"GET {path}", response, (200,))
    return job


def _phase(job: BatchJobOut) -> str:
    """What a running job is doing: reading its file (counting), then applying its trips."""
    if job.status == "running" and job.progress["read_s"]:
        return "applying"
    return job.status


def _share(job: BatchJobOut) -> tuple[int, int]:
    """How far a live job is, and of what: the file's bytes while it is read, then its trips
    (a job has read its whole file long before it has applied its trips: its bar stood at
    100% through the applying)."""
    progress = job.progress
    if _phase(job) == "applying":
        done = progress["trips_applied"] + progress["trips_duplicate"]
        return done, max(1, progress["trips_seen"] - progress["trips_failed"])
    return progress["bytes_read"], job.size_bytes


def _rows(job: BatchJobOut) -> str:
    return f"{job.progress['rows_read']:,} rows, {job.progress['errors']} errors"


def _print_summary(job: BatchJobOut, out: TextIO) -> None:
    progress = job.progress
    print(
        f"job {job.job_id} {job.status}: {progress['rows_read']:,} rows, "
        f"{progress['trips_applied']} trips applied, {progress['trips_duplicate']} already "
        f"recorded, {progress['trips_failed']} failed, {progress['vehicles_done']} vehicles, "
        f"{progress['errors']} errors (read {progress['read_s']} s, apply {progress['apply_s']} s)",
        file=out,
    )
    for error in job.errors[:10]:  # as JSON, as the service reports them
        print(f"  {json.dumps(error, ensure_ascii=False)}", file=out)
