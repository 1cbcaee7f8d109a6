"""Service settings: one pydantic-settings class, environment prefix RISKPRICING_."""

from __future__ import annotations

from functools import lru_cache

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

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
    migrate_on_start: bool = Field(True, description="Run Alembic migrations at start-up.")
    max_body_bytes: int = Field(
        64 * 1024 * 1024, ge=1024, description="Largest request body accepted, in bytes."
    )
    max_frames_per_trip: int = Field(2_000_000, ge=1, description="Largest trip, in frames.")
    max_intervals: int = Field(
        200, ge=1, description="Largest D accepted (profiles carry (D+3)^2 counts)."
    )
    sqlite_busy_timeout_s: float = Field(
        30.0, gt=0, description="How long a SQLite writer waits for the write lock."
    )


@lru_cache
def get_settings() -> Settings:
    """The process's settings, read once; tests override the dependency."""
    return Settings()
