"""Service settings: one pydantic-settings class, environment prefix RISKPRICING_."""

from __future__ import annotations

from functools import lru_cache

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

from app.schemas.calibrations import MAX_CLAIM_ROWS

DEFAULT_DATABASE_URL = "sqlite:///./riskpricing.db"


class Settings(BaseSettings):
    """Everything the service can be told from its environment."""

    model_config = SettingsConfigDict(env_prefix="RISKPRICING_", extra="ignore")

    database_url: str = Field(
        DEFAULT_DATABASE_URL,
        description="SQLAlchemy URL. SQLite (a file, the default) or postgresql://...",
    )
    bootstrap_api_key: SecretStr | None = Field(
        None,
        min_length=32,
        description="On a database without tenants, the first tenant gets this key (at least "
        "32 characters: keys are stored as an unsalted hash); without it a key is generated "
        "and printed once.",
    )
    auth_cache_ttl_s: float = Field(
        5.0,
        ge=0,
        le=3600,
        description="How long a process trusts a key it has accepted without asking the "
        "database again, in seconds: a key revoked in the database stops working within this "
        "time. 0 checks every request.",
    )
    migrate_on_start: bool = Field(True, description="Run Alembic migrations at start-up.")
    max_body_bytes: int = Field(
        64 * 1024 * 1024, ge=1024, description="Largest request body accepted, in bytes."
    )
    max_body_bytes_in_flight: int = Field(
        256 * 1024 * 1024,
        ge=1024,
        description="Bytes of request bodies a process holds at once, all requests together "
        "(batch uploads, streamed to disk, aside); a body that would go over is a 503 with "
        "Retry-After.",
    )
    body_read_timeout_s: float = Field(
        30.0,
        gt=0,
        description="A request body must arrive in full within this many seconds of the "
        "route's first read (a 408); a batch upload, each of its chunks.",
    )
    cpu_processes: int = Field(
        1,
        ge=1,
        le=64,
        description="Processes each service worker counts large request bodies in, so that "
        "its event loop stays free; spawned at the first such body.",
    )
    inline_body_bytes: int = Field(
        1024 * 1024,
        ge=0,
        description="Trip bodies up to this size are counted on the event loop (a few "
        "milliseconds); larger ones in the worker's CPU processes.",
    )
    max_frames_per_trip: int = Field(2_000_000, ge=1, description="Largest trip, in frames.")
    max_intervals: int = Field(
        32,
        ge=1,
        description="Largest D of a vehicle's or a tenant's state space (state-counts' config, "
        "a tenant's --state-space): every trip of such a vehicle stores its (D+3)^2 counts "
        "and a profile of the same size.",
    )
    max_solve_intervals: int = Field(
        400,
        ge=1,
        description="Largest D of POST /v1/model/solve, which stores nothing but answers with "
        "the dense (D+3)^2 transition matrix.",
    )
    density_bin_veh_per_km: float = Field(
        0.5,
        ge=0.01,
        le=1000.0,
        description="Traffic densities are kept as the nearest multiple of this bin (veh/km, a "
        "multiple of 0.01): a vehicle holds at most 1,000 / bin + 1 density keys, however many "
        "distinct densities its frames carry.",
    )
    prior_sync_max_vehicles: int = Field(
        2000,
        ge=0,
        description="A fleet prior (POST /v1/priors, source fleet) of a tenant with at most "
        "this many vehicles is fitted during the request, in the worker's CPU process; one "
        "with more is a job of the batch queue (a 202 to poll).",
    )
    max_claim_rows: int = Field(
        MAX_CLAIM_ROWS,
        ge=1,
        le=MAX_CLAIM_ROWS,
        description="Most claim rows one calibration takes, JSON or CSV (at most the request "
        "schema's 1,000,000): counted before any row is validated.",
    )
    batch_dir: str = Field(
        "./riskpricing-batches", description="Where uploaded trip logs are kept until ingested."
    )
    max_batch_bytes: int = Field(
        16 * 1024**3, ge=1024, description="Largest trip-log upload, in bytes (as sent)."
    )
    batch_max_decompressed_bytes: int = Field(
        64 * 1024**3,
        ge=1024,
        description="Most bytes a trip log may hold once decompressed (a gzip stream as it "
        "inflates, a text file as it is, a Parquet file's columns read, uncompressed): a job "
        "over it fails with the reason, nothing applied.",
    )
    batch_max_rows: int = Field(
        500_000_000,
        ge=1,
        description="Most rows a trip log may hold: a job over it fails with the reason, "
        "nothing applied.",
    )
    batch_max_queued_uploads: int = Field(
        1000,
        ge=1,
        description="Most uploads of one tenant queued or running at once; another is a 429 "
        "until some have finished.",
    )
    batch_max_queued_bytes: int = Field(
        64 * 1024**3,
        ge=1024,
        description="Most bytes (as sent) of one tenant's queued or running uploads on disk; "
        "an upload that would go over is a 429 (and is deleted) until some have finished.",
    )
    batch_chunk_rows: int = Field(
        65_536, ge=1, description="Rows read per chunk of a trip log (bounds the memory)."
    )
    batch_chunk_bytes: int = Field(
        64 * 1024**2,
        ge=1024**2,
        description=(
            "Most bytes of decoded columns a chunk of a trip log holds: a chunk ends at "
            "batch_chunk_rows rows or here, whichever comes first (a chunk always takes one of "
            "the reader's 1 MiB blocks of the file; a line of 2 MiB fails the job, one of 1 MiB "
            "never)."
        ),
    )
    batch_trip_memory_mb: float = Field(
        16.0,
        gt=0,
        description=(
            "Memory for the trips a batch job holds open (up to twice this while a chunk has "
            "rows of more trips); the others wait in a scratch file beside the upload, so a "
            "job's memory does not grow with its file or its number of trips."
        ),
    )
    run_batch_worker: bool = Field(True, description="Run the batch worker in this process.")
    batch_poll_s: float = Field(0.5, gt=0, description="How often an idle worker looks for jobs.")
    batch_lease_s: float = Field(
        10.0,
        gt=0,
        description="A running job's lease: its worker renews it every quarter of this, so a "
        "job whose worker died is taken over within this many seconds.",
    )
    batch_max_attempts: int = Field(
        3,
        ge=1,
        description=(
            "A batch job whose own work failed this many times (an error reading or counting "
            "it, a full scratch disk) is failed instead of being tried again. A crash of the "
            "service, a database outage or a shutdown does not count."
        ),
    )
    expose_loop_lag: bool = Field(
        False,
        description="Tests only: serve the worker's worst event-loop lateness at "
        "GET /_test/loop-lag.",
    )
    shutdown_grace_s: float = Field(
        20.0,
        gt=0,
        description="After SIGTERM or SIGINT, how long the process lets requests in flight "
        "finish before it ends regardless (exit status 70).",
    )
    idempotency_ttl_s: float = Field(
        7 * 24 * 3600.0,
        gt=0,
        description="How long the response to a request with an Idempotency-Key is replayed, "
        "in seconds; then the key is free again and its record is deleted.",
    )
    cache_mb: float = Field(
        128.0,
        ge=0,
        description="Memory each process gives its memos of parsed profiles, priors, "
        "calibrations and priced quotes, all together, in MiB; the least recently used go "
        "first. 0 keeps none.",
    )
    batch_max_crashes: int = Field(
        3,
        ge=1,
        description=(
            "A batch job whose attempts ended this many times in a row with no recorded "
            "outcome (its process died: killed, out of memory, a crash in a library) and no "
            "further than the one before is failed, so that no file can keep the workers in a "
            "crash loop. Outages and jobs given back at shutdown do not count."
        ),
    )
    sqlite_busy_timeout_s: float = Field(
        30.0, gt=0, description="How long a SQLite writer waits for the write lock."
    )


@lru_cache
def get_settings() -> Settings:
    """The process's settings, read once; tests override the dependency."""
    return Settings()
