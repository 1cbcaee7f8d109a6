"""The calling tenant as it sees itself, and the one setting it may change (SPEC 11, 12)."""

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


class TenantPatch(BaseModel):
    """What a tenant may change about itself."""

    model_family: ModelFamily = Field(
        description="The family quotes use from now on. Quotes issued before keep theirs; an "
        "active calibration fitted under the other family becomes stale.",
    )

    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"examples": [{"model_family": "per_state"}]}
    )
