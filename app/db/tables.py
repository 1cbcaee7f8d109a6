"""The ORM tables. Quotes and profiles are immutable once written."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    CheckConstraint,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import Mapped, declared_attr, mapped_column

from app.db.base import Base, UTCDateTime, utc_now


class Tenant(Base):
    """An insurer: it owns vehicles, profiles and quotes, and holds API keys. Its model family
    may change (`PATCH /v1/tenant`); its name and state space do not."""

    __tablename__ = "tenants"
    __table_args__ = (
        CheckConstraint("model_family IN ('paper', 'per_state')", name="model_family"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    state_space: Mapped[dict[str, Any] | None] = mapped_column(JSON, default=None)
    #: The model family its vehicles are priced with (docs/model.md, section 14): "paper" or
    #: "per_state".
    model_family: Mapped[str] = mapped_column(String(16), default="paper", server_default="paper")
    #: When a batch worker last claimed one of its jobs: a worker claims for the tenant that has
    #: waited longest since (one never served first), so tenants take turns (`job_queue`).
    batch_claimed_at: Mapped[datetime | None] = mapped_column(UTCDateTime, default=None)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)


class ApiKey(Base):
    """An API key, stored as the SHA-256 of the key; the key itself is never kept."""

    __tablename__ = "api_keys"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    tenant_id: Mapped[int] = mapped_column(ForeignKey("tenants.id", ondelete="CASCADE"))
    key_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    label: Mapped[str] = mapped_column(String(200), default="")
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)
    revoked_at: Mapped[datetime | None] = mapped_column(UTCDateTime, default=None)


class Vehicle(Base):
    """A tenant's vehicle and its sufficient statistic: the summed transition counts."""

    __tablename__ = "vehicles"
    __table_args__ = (UniqueConstraint("tenant_id", "vehicle_id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    tenant_id: Mapped[int] = mapped_column(ForeignKey("tenants.id", ondelete="CASCADE"))
    vehicle_id: Mapped[str] = mapped_column(String(128))
    state_space: Mapped[dict[str, Any]] = mapped_column(JSON)
    counts: Mapped[dict[str, Any]] = mapped_column(JSON)
    profile_version: Mapped[int] = mapped_column(Integer, default=0)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)
    # The latest profile's figures a listing reads without its body (`listing_columns`),
    # written with the profile (`profiles.refit`); null while the vehicle has none. latest_h0
    # is the profile's h0, null where its data do not determine it.
    latest_h0: Mapped[float | None] = mapped_column(Float, default=None)
    latest_n_trips: Mapped[int | None] = mapped_column(BigInteger, default=None)
    latest_n_frames: Mapped[int | None] = mapped_column(BigInteger, default=None)
    latest_fitted_at: Mapped[datetime | None] = mapped_column(UTCDateTime, default=None)


class Trip(Base):
    """One trip's telemetry summary; (vehicle, trip_id) is unique, so a trip counts once.
    Trips are recorded in the order of their primary keys, never changed."""

    __tablename__ = "trips"
    __table_args__ = (UniqueConstraint("vehicle_pk", "trip_id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    vehicle_pk: Mapped[int] = mapped_column(ForeignKey("vehicles.id", ondelete="CASCADE"))
    trip_id: Mapped[str] = mapped_column(String(128))
    content_sha256: Mapped[str] = mapped_column(String(64))
    #: `TripSummaryOut` in its JSON form but for `transition_counts`, which is `counts`.
    summary: Mapped[dict[str, Any]] = mapped_column(JSON)
    #: The trip's (D+3) x (D+3) counts as a compact record (`count_records.pack_counts`).
    counts: Mapped[bytes] = mapped_column(LargeBinary)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)


class TripSums(Base):
    """A vehicle's trips summed (`models.TripHistory`): their number, their transitions out of
    rows 1..D, their counts and each part's between-trip moments. One row per vehicle with
    trips, written in the transaction that records them, under the vehicle's lock."""

    __tablename__ = "trip_sums"

    vehicle_pk: Mapped[int] = mapped_column(
        ForeignKey("vehicles.id", ondelete="CASCADE"), primary_key=True
    )
    n_trips: Mapped[int] = mapped_column(BigInteger)
    transitions: Mapped[int] = mapped_column(BigInteger)
    #: The trips' summed counts (`count_records.pack_counts`).
    counts: Mapped[bytes] = mapped_column(LargeBinary)
    #: Each part's sums of k, n, k^2, k n, n^2 and n^3 (`stored_counts.moments_to_json`): JSON,
    #: whose integers are exact past 64 bits.
    moments: Mapped[dict[str, Any]] = mapped_column(JSON)


class DriftCheckpoint(Base):
    """The cumulative counts of a vehicle's first `n_trips` trips, kept where the drift test
    may cut them (`models.trip_history`): a few dozen per vehicle, whatever its trips."""

    __tablename__ = "drift_checkpoints"

    vehicle_pk: Mapped[int] = mapped_column(
        ForeignKey("vehicles.id", ondelete="CASCADE"), primary_key=True
    )
    n_trips: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    transitions: Mapped[int] = mapped_column(BigInteger)
    counts: Mapped[bytes] = mapped_column(LargeBinary)


class CountUpload(Base):
    """Aggregated counts posted for a vehicle; `upload_id`, when given, makes a retry safe."""

    __tablename__ = "count_uploads"
    __table_args__ = (UniqueConstraint("vehicle_pk", "upload_id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    vehicle_pk: Mapped[int] = mapped_column(ForeignKey("vehicles.id", ondelete="CASCADE"))
    upload_id: Mapped[str | None] = mapped_column(String(128), default=None)
    content_sha256: Mapped[str] = mapped_column(String(64))
    counts: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)


class RiskProfile(Base):
    """A fitted risk profile: one per refit, numbered per vehicle, never changed."""

    __tablename__ = "risk_profiles"
    __table_args__ = (UniqueConstraint("vehicle_pk", "version"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    vehicle_pk: Mapped[int] = mapped_column(ForeignKey("vehicles.id", ondelete="CASCADE"))
    version: Mapped[int] = mapped_column(Integer)
    fitted_at: Mapped[datetime] = mapped_column(UTCDateTime)
    model_version: Mapped[str] = mapped_column(String(32))
    body: Mapped[dict[str, Any]] = mapped_column(JSON)


class VersionedRecord:
    """A tenant's record numbered per tenant, never changed but for `active`; at most one per
    tenant is active (a partial unique index says so). Its queries: `app.db.versioned`."""

    __tablename__: str

    @declared_attr.directive
    def __table_args__(cls) -> tuple[Any, ...]:  # noqa: N805 - a class attribute, made per class
        return (
            UniqueConstraint("tenant_id", "version"),
            Index(
                f"uq_{cls.__tablename__}_active_tenant_id",
                "tenant_id",
                unique=True,
                sqlite_where=text("active"),
                postgresql_where=text("active"),
            ),
        )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    tenant_id: Mapped[int] = mapped_column(ForeignKey("tenants.id", ondelete="CASCADE"))
    version: Mapped[int] = mapped_column(Integer)
    active: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)
    body: Mapped[dict[str, Any]] = mapped_column(JSON)


class Prior(VersionedRecord, Base):
    """A tenant's fleet prior (docs/model.md, section 10), fitted from its vehicles or set by
    hand."""

    __tablename__ = "priors"

    prior_id: Mapped[str] = mapped_column(String(40), unique=True)


class Calibration(VersionedRecord, Base):
    """A tenant's calibration to claims experience (docs/model.md, section 11)."""

    __tablename__ = "calibrations"

    calibration_id: Mapped[str] = mapped_column(String(40), unique=True)
    #: The prior the calibration's basis used (null: the MLE); another active prior makes it
    #: stale.
    prior_pk: Mapped[int | None] = mapped_column(
        ForeignKey("priors.id", ondelete="SET NULL"), default=None
    )


class Quote(Base):
    """An issued quote with its inputs, outputs, profile version and model version. A quote
    of a vehicle not yet seen (`new_vehicle`) has no vehicle row: `vehicle_pk` is null. What a
    listing reads of its body is in columns of its own (`services.listing_columns`), written
    with it."""

    __tablename__ = "quotes"
    __table_args__ = (
        Index("ix_quotes_vehicle_pk_id", "vehicle_pk", "id"),
        # A tenant's latest quote per vehicle (`db.portfolio`), from the index alone.
        Index("ix_quotes_tenant_id_vehicle_pk_id", "tenant_id", "vehicle_pk", "id"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    quote_id: Mapped[str] = mapped_column(String(40), unique=True)
    tenant_id: Mapped[int] = mapped_column(ForeignKey("tenants.id", ondelete="CASCADE"))
    vehicle_pk: Mapped[int | None] = mapped_column(
        ForeignKey("vehicles.id", ondelete="CASCADE"), default=None
    )
    profile_version: Mapped[int | None] = mapped_column(Integer, default=None)
    model_version: Mapped[str] = mapped_column(String(32))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)
    body: Mapped[dict[str, Any]] = mapped_column(JSON)
    #: The exposure the quote states: "trips" (`exposure.trips_per_year`) or "hours"
    #: (`exposure.driving_hours_per_year`).
    basis: Mapped[str] = mapped_column(String(8))
    #: The quoted expected claims per unit of that exposure: `expected_claims_per_year` over
    #: the exposure given (claims per trip, or per driving hour); null where it is 0.
    frequency: Mapped[float | None] = mapped_column(Float, default=None)
    #: The body's `basis`: "posterior_mean" or "mle" (the body's default for older quotes).
    pricing_basis: Mapped[str] = mapped_column(String(16))
    #: The renewal run that issued it (null: issued by a request).
    run_id: Mapped[str | None] = mapped_column(String(40), default=None)


#: The kinds of batch job (`BatchJob.kind`).
TRIP_LOG, FLEET_PRIOR = "trip_log", "fleet_prior"


class BatchJob(Base):
    """An uploaded trip log and the job that ingests it (status, progress, error report)."""

    __tablename__ = "batch_jobs"
    __table_args__ = (
        UniqueConstraint("tenant_id", "idempotency_key"),
        Index("ix_batch_jobs_status_id", "status", "id"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[str] = mapped_column(String(40), unique=True)
    tenant_id: Mapped[int] = mapped_column(ForeignKey("tenants.id", ondelete="CASCADE"))
    #: "trip_log": an upload counted into its vehicles; "fleet_prior": a fleet prior fitted
    #: (`services.prior_jobs`) as `request` asks. A fleet prior's job has no upload: its path
    #: and format are empty, its size 0, its content_sha256 its request's.
    kind: Mapped[str] = mapped_column(String(16), default=TRIP_LOG, server_default=TRIP_LOG)
    request: Mapped[dict[str, Any] | None] = mapped_column(JSON, default=None)
    idempotency_key: Mapped[str | None] = mapped_column(String(255), default=None)
    status: Mapped[str] = mapped_column(String(16))
    file_format: Mapped[str] = mapped_column(String(16))
    compressed: Mapped[bool] = mapped_column(Boolean)
    strict: Mapped[bool] = mapped_column(Boolean)
    path: Mapped[str] = mapped_column(String(1024))
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    content_sha256: Mapped[str] = mapped_column(String(64))
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    failures: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    # Attempts in a row that ended with no recorded outcome (their process died) and got no
    # further than `crash_mark`, the furthest such an attempt got (`job_queue.progress_mark`).
    crashes: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    crash_mark: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")
    lease_until: Mapped[datetime | None] = mapped_column(UTCDateTime, default=None)
    progress: Mapped[dict[str, Any]] = mapped_column(JSON)
    errors: Mapped[list[dict[str, Any]]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime, default=None)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime, default=None)

    @property
    def upload(self) -> Path | None:
        """The job's upload (None: a fleet prior's job has none)."""
        return Path(self.path) if self.kind == TRIP_LOG else None


class IdempotencyRecord(Base):
    """The stored response of a POST made with an Idempotency-Key."""

    __tablename__ = "idempotency_records"
    __table_args__ = (UniqueConstraint("tenant_id", "key"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    tenant_id: Mapped[int] = mapped_column(ForeignKey("tenants.id", ondelete="CASCADE"))
    key: Mapped[str] = mapped_column(String(255))
    request_sha256: Mapped[str] = mapped_column(String(64))
    status_code: Mapped[int] = mapped_column(Integer)
    headers: Mapped[dict[str, str]] = mapped_column(JSON)
    body: Mapped[bytes] = mapped_column(LargeBinary)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)
