"""The calling tenant as it sees itself, and the one setting it may change: its model family."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict, Field

from app.schemas.common import ModelFamily, ResolvedStateSpace


class TenantOut(BaseModel):
    """The tenant whose API key made the request."""

    name: str = Field(description="The tenant's name.")
    model_family: ModelFamily = Field(
        description="The family its vehicles are priced with: `paper` (alpha and beta shared by "
        "all conflict rows) or `per_state` (per row, shrunk toward the shared estimate)."
    )
    config: ResolvedStateSpace = Field(description="The state space of its new vehicles.")
    created_at: datetime = Field(description="When the tenant was created (UTC).")

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "name": "default",
                    "model_family": "per_state",
                    "config": {
                        "frame_period_s": 0.0667,
                        "detect_s": 2.4,
                        "deadline_s": 0.8,
                        "n_intervals": 8,
                        "sigma_s": 0.2,
                        "conflict_state": 2,
                    },
                    "created_at": "2026-12-18T09:30:00Z",
                }
            ]
        }
    )


class TenantPatch(BaseModel):
    """What a tenant may change about itself."""

    model_family: ModelFamily = Field(
        description="The family quotes use from now on. Quotes issued before keep theirs; an "
        "active calibration fitted under the other family becomes stale.",
    )

    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"examples": [{"model_family": "per_state"}]}
    )
