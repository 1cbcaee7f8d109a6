"""Trip telemetry and aggregated state counts posted for a vehicle."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

from app.schemas.common import (
    Count,
    Density,
    Identifier,
    ResolvedStateSpace,
    StateSpaceConfig,
    Strict,
)
from app.schemas.profiles import ProfileOut

FiniteOrNull = Annotated[float | None, Field(allow_inf_nan=False, strict=True)]
Finite = Annotated[float, Field(allow_inf_nan=False, strict=True)]


class ColumnarFrames(Strict):
    """A trip's frames as columns of equal length (SI units; null where there is no leader).

    The TTC comes from positions (x_lead_m with x_follow_m, v_follow_mps, v_lead_mps,
    length_m), or from gap_m (with both speeds), or from ttc_s: give exactly one source.
    """

    t_s: list[Finite] = Field(description="Timestamps, seconds, strictly increasing.")
    x_follow_m: list[Finite] | None = Field(None, description="Follower position, metres.")
    v_follow_mps: list[Finite] | None = Field(None, description="Follower speed, m/s (>= 0).")
    x_lead_m: list[FiniteOrNull] | None = Field(
        None, description="Leader position, metres; null when there is no leader."
    )
    v_lead_mps: list[FiniteOrNull] | None = Field(
        None, description="Leader speed, m/s (>= 0); null when there is no leader."
    )
    length_m: list[FiniteOrNull] | None = Field(
        None,
        description="Length between the two reference points, metres: the leader's length "
        "when positions are front bumpers. Ignored where there is no leader.",
    )
    gap_m: list[FiniteOrNull] | None = Field(
        None, description="Measured bumper-to-bumper gap, metres; null when there is no leader."
    )
    ttc_s: list[FiniteOrNull] | None = Field(
        None, description="TTC reported by the vehicle (FCW), seconds; null when not approaching."
    )
    density_veh_per_km: list[FiniteOrNull] | None = Field(
        None, description="Traffic density per frame, veh/km; null where unknown."
    )


class FrameRow(Strict):
    """One frame, the same fields as the columns."""

    t_s: Finite = Field(description="Timestamp, seconds.")
    x_follow_m: FiniteOrNull = Field(None, description="Follower position, metres.")
    v_follow_mps: FiniteOrNull = Field(None, description="Follower speed, m/s (>= 0).")
    x_lead_m: FiniteOrNull = Field(None, description="Leader position, metres; null: none.")
    v_lead_mps: FiniteOrNull = Field(None, description="Leader speed, m/s; null: no leader.")
    length_m: FiniteOrNull = Field(
        None, description="Length between the two reference points, metres."
    )
    gap_m: FiniteOrNull = Field(None, description="Bumper-to-bumper gap, metres; null: none.")
    ttc_s: FiniteOrNull = Field(None, description="Reported TTC, seconds; null: not approaching.")
    density_veh_per_km: FiniteOrNull = Field(None, description="Traffic density, veh/km.")


class TripFields(Strict):
    """Everything of a trip request but its frames (which are decoded column by column)."""

    trip_id: Identifier = Field(description="The client's id of the trip, unique per vehicle.")
    density_veh_per_km: Density | None = None
    flow_veh_per_h: float | None = Field(None, ge=0, allow_inf_nan=False)
    speed_km_per_h: float | None = Field(None, gt=0, allow_inf_nan=False)

    @model_validator(mode="after")
    def _one_traffic_measure(self) -> TripFields:
        if self.density_veh_per_km is not None and self.flow_veh_per_h is not None:
            raise ValueError("give density_veh_per_km or flow_veh_per_h, not both")
        return self


class TripRequest(Strict):
    """One trip of one vehicle. Posting the same trip_id again does not count it twice."""

    trip_id: Identifier = Field(description="The client's id of the trip, unique per vehicle.")
    density_veh_per_km: Density | None = Field(
        None, description="Traffic density of the trip, veh/km."
    )
    flow_veh_per_h: float | None = Field(
        None,
        ge=0,
        allow_inf_nan=False,
        description="Traffic flow q, veh/h; density k = q / v with v = speed_km_per_h.",
    )
    speed_km_per_h: float | None = Field(
        None,
        gt=0,
        allow_inf_nan=False,
        description="Traffic speed v for flow_veh_per_h, km/h; default: the trip's mean "
        "follower speed.",
    )
    frames: ColumnarFrames | list[FrameRow] = Field(
        description="Columnar frames (preferred), or a list of row objects."
    )

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "trip_id": "2026-12-14T08:02:11Z-0001",
                    "density_veh_per_km": 22.5,
                    "frames": {
                        "t_s": [0.0, 0.0667, 0.1333, 0.2],
                        "x_follow_m": [0.0, 1.0, 2.0, 3.0],
                        "v_follow_mps": [15.0, 15.0, 15.1, 15.2],
                        "x_lead_m": [40.0, 40.6, None, None],
                        "v_lead_mps": [9.0, 9.0, None, None],
                        "length_m": [4.5, 4.5, None, None],
                    },
                }
            ]
        },
    )

    @model_validator(mode="after")
    def _one_traffic_measure(self) -> TripRequest:
        if self.density_veh_per_km is not None and self.flow_veh_per_h is not None:
            raise ValueError("give density_veh_per_km or flow_veh_per_h, not both")
        return self


class TripSummaryOut(BaseModel):
    """What one trip's telemetry gave."""

    trip_id: str = Field(description="The client's id of the trip.")
    n_frames: int = Field(description="Frames of the trip.")
    n_segments: int = Field(description="Segments after splitting at gaps > 1.5 frame periods.")
    n_transitions: int = Field(description="Transitions counted, terminal ones included.")
    n_crashes: int = Field(description="Crash events (entries into state D+1).")
    truncated: bool = Field(description="A segment ended outside state 0 and the crash state.")
    n_truncated_segments: int = Field(description="Segments that ended in states 1..D.")
    n_skipped_frames: int = Field(description="Frames skipped after crashes.")
    min_ttc_s: float | None = Field(description="Smallest TTC, seconds; null if never approaching.")
    state_frames: list[int] = Field(description="Frames observed in each state 0..D+1.")
    density_veh_per_km: float | None = Field(description="The trip's traffic density used.")
    transition_counts: list[list[int]] = Field(description="The trip's (D+3) x (D+3) counts.")


class TripResponse(BaseModel):
    """The trip's summary and the vehicle's refreshed profile."""

    trip: TripSummaryOut
    duplicate: bool = Field(
        description="True when this trip_id was already recorded with the same frames: "
        "nothing was counted again."
    )
    profile: ProfileOut


class Transition(Strict):
    """A sparse count: `count` transitions from state `from` to state `to`."""

    from_state: int = Field(alias="from", ge=0, description="State the transitions leave.")
    to_state: int = Field(alias="to", ge=0, description="State they enter (D+2: terminal).")
    count: Count = Field(description="Number of transitions.")

    model_config = ConfigDict(extra="forbid", populate_by_name=True)


class StateCountsRequest(Strict):
    """Aggregated transition counts under a stated config (dense matrix or sparse triples)."""

    config: StateSpaceConfig = Field(default_factory=StateSpaceConfig)
    upload_id: Identifier | None = Field(
        None, description="Optional id of this upload; posting it again counts nothing twice."
    )
    transition_counts: list[list[Count]] | None = Field(
        None, description="(D+3) x (D+3) non-negative integers, terminal state last."
    )
    transitions: list[Transition] | None = Field(None, description="Sparse (from, to, count).")
    n_trips: Count = Field(0, description="Trips the counts came from.")
    density_veh_per_km: Density | None = Field(
        None, description="Traffic density of the data, veh/km."
    )

    @model_validator(mode="after")
    def _one_form(self) -> StateCountsRequest:
        if (self.transition_counts is None) == (self.transitions is None):
            raise ValueError("give exactly one of transition_counts and transitions")
        return self


class StateCountsResponse(BaseModel):
    """The vehicle's refreshed profile after adding the counts."""

    duplicate: bool = Field(description="True when this upload_id was already recorded.")
    config: ResolvedStateSpace
    profile: ProfileOut
