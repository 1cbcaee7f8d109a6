"""POST /v1/model/solve: the chain, h, g and risk entropy for given parameters."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator

from app.schemas.common import (
    Density,
    Probability,
    ResolvedStateSpace,
    StateSpaceConfig,
    Strict,
)


class P0ModelIn(Strict):
    """logit p0(k) = intercept + slope_per_veh_per_km * k."""

    intercept: float = Field(allow_inf_nan=False, description="Logit of p0 at k = 0.")
    slope_per_veh_per_km: float = Field(
        0.0, allow_inf_nan=False, description="Change of logit p0 per veh/km of density."
    )


class SolveRequest(Strict):
    """Chain parameters. Give p0, or p0_model with density_veh_per_km."""

    config: StateSpaceConfig = Field(default_factory=StateSpaceConfig)
    alpha: Probability = Field(description="Error probability alpha.")
    beta: Probability = Field(description="Delay probability beta (alpha + beta <= 1).")
    p0: Probability | None = Field(
        None, description="P(stay in free driving | the trip goes on), at the traffic density."
    )
    p0_model: P0ModelIn | None = Field(None, description="p0 as a logistic function of density.")
    density_veh_per_km: Density | None = Field(
        None, description="Traffic density k for p0_model, veh/km."
    )
    p3: Probability = Field(description="P(the trip ends) from free driving, per frame.")

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "config": {
                        "frame_period_s": 0.0666667,
                        "sigma_s": 0.2,
                        "conflict_threshold_s": 1.4,
                    },
                    "alpha": 0.02,
                    "beta": 0.34,
                    "p0": 0.9,
                    "p3": 0.01,
                }
            ]
        },
    )

    @model_validator(mode="after")
    def _one_p0(self) -> SolveRequest:
        if (self.p0 is None) == (self.p0_model is None):
            raise ValueError("give exactly one of p0 and p0_model")
        if self.p0_model is not None and self.density_veh_per_km is None:
            raise ValueError("p0_model needs density_veh_per_km")
        return self


class StateOut(BaseModel):
    """One state of the chain and its TTA interval (low, high]."""

    index: int = Field(description="0 free driving, 1..D risk states, D+1 crash, D+2 terminal.")
    kind: str = Field(description="free, tension, conflict, relaxation, crash or terminal.")
    tta_low_s: float | None = Field(description="Lower TTA bound, seconds; null for -infinity.")
    tta_high_s: float | None = Field(description="Upper TTA bound, seconds (closed).")


class SolveResponse(BaseModel):
    """The chain and its exit analysis. Values per state run over 0..D+2 (terminal last)."""

    config: ResolvedStateSpace
    states: list[StateOut] = Field(description="States 0..D+2 with their TTA intervals.")
    conflict_state: int = Field(description="The conflict state c.")
    p0: float = Field(description="The free-driving probability used.")
    transition_matrix: list[list[float]] = Field(description="(D+3) x (D+3), eq. 11.")
    h: list[float] = Field(description="P(accident before the trip ends) from each state.")
    g_frames: list[float | None] = Field(
        description="Expected frames to the first accident over successive trips; null where "
        "infinite (see accident_reachable and trip_terminates)."
    )
    g_s: list[float | None] = Field(description="g in seconds (frames x frame period).")
    accident_reachable: list[bool] = Field(description="Whether the crash can happen from there.")
    trip_terminates: list[bool] = Field(description="Whether a trip from there surely ends.")
    expected_trip_frames: float | None = Field(
        description="Expected trip length from state 0, frames; null if trips may never end."
    )
    expected_trip_s: float | None = Field(description="Expected trip length, seconds.")
    risk_entropy_s: float | None = Field(
        description="H(TTA) = E[TTA] over the occupancy of a trip, seconds (eq. 5)."
    )
    shannon_entropy_bits: float | None = Field(
        description="Shannon entropy of that occupancy, bits."
    )
