"""A vehicle's fitted risk profile (docs/service.md, Data and versions)."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, Field, model_validator

from app.schemas.common import ResolvedStateSpace
from app.schemas.fit import FamiliesOut, GoodnessOfFitOut
from app.schemas.priors import ProfileCredibility


class Interval(BaseModel):
    """A 95% interval [low, high]."""

    low: float = Field(description="Lower end.")
    high: float = Field(description="Upper end.")


class P0ModelOut(BaseModel):
    """The fitted logistic model of p0 in traffic density."""

    intercept: float | None = Field(
        description="logit p0 at k = 0; null when every observation stayed (p0 = 1) or moved "
        "(p0 = 0), see p0_at_reference."
    )
    slope_per_veh_per_km: float = Field(description="0 for an intercept-only fit.")
    intercept_se: float | None = Field(description="Standard error of the intercept.")
    slope_se: float | None = Field(description="Standard error of the slope, per veh/km.")
    intercept_slope_cov: float | None = Field(
        None,
        description="Covariance of the intercept and slope estimates (null for an intercept-"
        "only fit, and in profiles fitted before it was recorded).",
    )
    slope_identifiable: bool = Field(
        description="False for an intercept-only fit (no or one density, or separated data)."
    )
    reference_density_veh_per_km: float | None = Field(
        description="Mean density of the data; quotes without traffic use it."
    )
    p0_at_reference: float = Field(description="p0 at the reference density.")
    n_observations: int = Field(description="Transitions out of state 0 fitted on.")


class PartTripTrials(BaseModel):
    """A part's trials in the vehicle's recorded trips."""

    trials: int = Field(description="T: their sum over the recorded trips.")
    squares: int = Field(description="S2: the sum over those trips of each one's trials squared.")


class ProfileTripTrials(BaseModel):
    """Per part, the trials of the vehicle's recorded trips (docs/model.md, section 10)."""

    gamma: PartTripTrials
    theta: PartTripTrials
    p3: PartTripTrials
    p0: PartTripTrials


class ProfileOut(BaseModel):
    """Risk profile of a vehicle: its counts, fitted parameters and what the chain says."""

    vehicle_id: str = Field(description="The client's id of the vehicle.")
    version: int = Field(description="1 for the first fit; every refit adds one.")
    fitted_at: datetime = Field(description="When this version was fitted (UTC).")
    model_version: str = Field(description="Version of the model's mathematics.")
    config: ResolvedStateSpace
    transition_counts: list[list[int]] = Field(description="Summed (D+3) x (D+3) counts.")
    n_frames: int = Field(description="Frames behind the counts.")
    n_trips: int = Field(description="Trips behind the counts.")
    n_crashes: int = Field(description="Crash events observed.")
    identifiable: bool = Field(description="Whether the data determine every parameter.")
    unidentifiable_parameters: list[str] = Field(
        description="Parameters the data do not determine (alpha, beta, p0, p3)."
    )
    alpha: float | None = Field(description="Error probability; null if not identifiable.")
    beta: float | None = Field(description="Delay probability; null if not identifiable.")
    alpha_se: float | None = Field(description="Standard error (observed information).")
    beta_se: float | None = Field(description="Standard error (observed information).")
    alpha_ci95: Interval | None = Field(description="Profile-likelihood 95% interval.")
    beta_ci95: Interval | None = Field(description="Profile-likelihood 95% interval.")
    non_adjacent_share: float | None = Field(
        description="Share of transitions out of states 1..D jumping more than one state."
    )
    p0_model: P0ModelOut | None = Field(description="Null without transitions out of state 0.")
    p0: float | None = Field(
        None,
        description="Free-driving probability at the reference density (the same number as "
        "p0_model.p0_at_reference; null without transitions out of state 0).",
    )
    p3: float | None = Field(description="P(trip ends) per frame in free driving.")
    h0: float | None = Field(description="P(accident) per trip at the reference density.")
    priceable_on_mle: bool = Field(
        True,
        description="Whether a quote on the mle basis can price this vehicle without "
        "overrides: false when the data do not determine a parameter (see "
        "unidentifiable_parameters) or when h0 = 0 (the data show no error leading toward a "
        "crash, so the MLE expects no accident and the premium would be 0). Such a quote is a "
        "422 naming vehicle_id; an active prior prices the vehicle on posterior_mean.",
    )
    accident_reachable: bool | None = Field(description="Whether h0 > 0 is possible at all.")
    g0_s: float | None = Field(description="Expected time to the first accident, seconds.")
    expected_trip_s: float | None = Field(description="Expected trip length, seconds.")
    risk_entropy_s: float | None = Field(description="H(TTA) of the fitted chain, seconds.")
    shannon_entropy_bits: float | None = Field(description="Entropy of the occupancy, bits.")
    empirical_risk_entropy_s: float | None = Field(description="H(TTA) of the data, seconds.")
    empirical_shannon_entropy_bits: float | None = Field(
        description="Entropy of the data's occupancy, bits."
    )
    fit: GoodnessOfFitOut | None = Field(
        None,
        description="The G-test of the paper's chain against the saturated chain on rows 1..D: "
        "fitted with the profile, and for profiles fitted before it existed computed "
        "from their counts when read. `GET /v1/vehicles/{vehicle_id}/fit` lists every row.",
    )
    families: FamiliesOut | None = Field(
        None,
        description="Both model families' fits to the counts, the likelihood-ratio test and "
        "BIC, whichever family the tenant prices with (as `fit`, for older profiles).",
    )
    trip_trials: ProfileTripTrials | None = Field(
        None,
        description="How the vehicle's trials of each part fall into its recorded trips, "
        "which a prior's between-trip correlation discounts them by (null: no recorded trips, "
        "or a profile fitted before model 1.2.0).",
    )
    credibility: ProfileCredibility | None = Field(
        None,
        description="Each part's estimate, prior, posterior and Z under the tenant's active "
        "prior, computed when read (null without one, or when the prior was made under another "
        "state space). Never stored: the profile itself does not change.",
    )

    @model_validator(mode="before")
    @classmethod
    def _derived(cls, data: Any) -> Any:
        """`p0` and `priceable_on_mle` follow from the other fields, so they are filled here
        whenever they are missing: a profile stored before they existed (stored profiles never
        change) reads back with them, and a new one is stored with them."""
        if not isinstance(data, dict) or ("p0" in data and "priceable_on_mle" in data):
            return data
        filled = dict(data)
        model = filled.get("p0_model")
        if "p0" not in filled:
            filled["p0"] = (
                model.get("p0_at_reference")
                if isinstance(model, dict)
                else getattr(model, "p0_at_reference", None)
            )
        if "priceable_on_mle" not in filled:
            h0 = filled.get("h0")
            filled["priceable_on_mle"] = (
                not filled.get("unidentifiable_parameters") and h0 is not None and h0 > 0
            )
        return filled
