"""Batch jobs: an uploaded trip log being ingested."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, Field

#: The trip-log formats the service reads, by media type.
FORMATS = {
    "text/csv": "csv",
    "application/x-ndjson": "ndjson",
    "application/vnd.apache.parquet": "parquet",
}
#: File-name endings that say a log's format (after an optional .gz).
SUFFIXES = {".csv": "csv", ".ndjson": "ndjson", ".jsonl": "ndjson", ".parquet": "parquet"}
#: The media type to send a file with, by its ending.
MEDIA_TYPES = {
    suffix: next(media for media, known in FORMATS.items() if known == fmt)
    for suffix, fmt in SUFFIXES.items()
}


class BatchJobOut(BaseModel):
    """A batch job: status, progress while it runs, and its error report."""

    job_id: str = Field(description="The job's id.")
    status: Literal["queued", "running", "succeeded", "failed"] = Field(
        description="queued, running, succeeded or failed."
    )
    file_format: str = Field(description="csv, ndjson or parquet.")
    compressed: bool = Field(description="Whether the upload was gzip-compressed.")
    strict: bool = Field(description="Whether one bad row fails the whole file.")
    size_bytes: int = Field(description="Size of the upload as sent, bytes.")
    content_sha256: str = Field(description="SHA-256 of the upload as sent.")
    attempts: int = Field(
        description="How many times a worker has started the job, or resumed it after it was "
        "given back (for another tenant's turn, or at a shutdown: neither is a failure)."
    )
    failures: int = Field(
        description="How many attempts failed in the job's own work; at the service's "
        "batch_max_attempts the job is failed. A crash, a database outage or a shutdown of "
        "the service is not counted: the job is run again."
    )
    crashes: int = Field(
        description="How many attempts in a row ended with no recorded outcome (the process "
        "running the job died) without getting further than the one before; at the service's "
        "batch_max_crashes the job is failed, so that no file keeps the workers in a crash loop.",
    )
    created_at: datetime = Field(description="When the upload was stored (UTC).")
    started_at: datetime | None = Field(description="When a worker first started it.")
    finished_at: datetime | None = Field(description="When it finished.")
    progress: dict[str, Any] = Field(
        description="bytes_read, rows_read, trips_seen, trips_failed, trips_applied, "
        "trips_duplicate (already recorded: not counted again), vehicles_done, errors, "
        "read_s and apply_s (seconds)."
    )
    errors: list[dict[str, Any]] = Field(
        description="The first 1,000 problems: line (header = line 1 for CSV), vehicle_id, "
        "trip_id, field and reason. An entry with `attempt` says why that earlier attempt was "
        "retried (it is not counted in progress.errors)."
    )
