"""Fleet priors (docs/model.md, section 10): fitted from a tenant's vehicles or set by hand,
versioned."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from app.schemas.common import ResolvedStateSpace, Strict
from app.schemas.fit import DispersionOut


class BetaParameters(Strict):
    """A Beta(a, b) distribution of a probability."""

    a: float = Field(gt=0, allow_inf_nan=False, description="First shape parameter, > 0.")
    b: float = Field(gt=0, allow_inf_nan=False, description="Second shape parameter, > 0.")


#: The shapes a manual prior may give. Beyond them the quadratures of a quote lose their
#: footing: a shape of 1e-300 made `beta_jacobi` divide by zero (every quote and profile read
#: of the tenant a 500), one of 1e-6 spread the logit grid over 10^8 points (a quote never
#: ended), and at 0.01 a quote took 40 s. The upper end is the strength at which a fleet fit
#: stops (10^6 observations' worth); a fitted prior is never refused, whatever its shapes.
MANUAL_SHAPE_MIN = 0.1
MANUAL_SHAPE_MAX = 1e6


class ManualBetaParameters(Strict):
    """A Beta(a, b) set by hand: each shape in [0.1, 10^6]."""

    a: float = Field(
        ge=MANUAL_SHAPE_MIN,
        le=MANUAL_SHAPE_MAX,
        allow_inf_nan=False,
        description="First shape parameter, 0.1 to 10^6.",
    )
    b: float = Field(
        ge=MANUAL_SHAPE_MIN,
        le=MANUAL_SHAPE_MAX,
        allow_inf_nan=False,
        description="Second shape parameter, 0.1 to 10^6.",
    )


class PriorParts(Strict):
    """A Beta for each part of the model: gamma = alpha + beta, theta = alpha / gamma, p3 and
    p0 (the last used for vehicles whose p0 has no density model)."""

    gamma: BetaParameters
    theta: BetaParameters
    p3: BetaParameters
    p0: BetaParameters


class PerStateStrength(Strict):
    """How strongly the per_state family shrinks each conflict row toward the vehicle's
    shared estimate: row i's gamma_i ~ Beta(s_g g, s_g (1 - g)) and theta_i ~
    Beta(s_t t, s_t (1 - t)) about the shared (g, t). A concentration is the number of the
    row's own transitions the shared estimate is worth."""

    gamma: float = Field(
        gt=0, le=1e6, allow_inf_nan=False, description="s_g, the concentration of gamma_i."
    )
    theta: float = Field(
        gt=0, le=1e6, allow_inf_nan=False, description="s_t, the concentration of theta_i."
    )


class PerStateFit(BaseModel):
    """The empirical-Bayes fit of the per_state strengths over the fleet's (vehicle, row)
    units, each unit's mean fixed at its vehicle's shared estimate."""

    gamma_units: int = Field(description="(vehicle, row) units gamma's fit used.")
    theta_units: int = Field(description="(vehicle, row) units theta's fit used.")
    gamma_capped: bool = Field(
        description="s_g ran to the cap (10^6): the rows do not differ beyond the noise."
    )
    theta_capped: bool = Field(description="s_t ran to the cap (10^6).")


class PriorRequest(Strict):
    """The body of POST /v1/priors: fit the prior from the tenant's vehicles by empirical
    Bayes (`source` "fleet"), or give the four parts' hyperparameters (`source` "manual")."""

    source: Literal["fleet", "manual"] = Field(
        description="fleet: fit from the tenant's vehicles; manual: the parts given here."
    )
    gamma: ManualBetaParameters | None = Field(None, description="Manual only: gamma's Beta.")
    theta: ManualBetaParameters | None = Field(None, description="Manual only: theta's Beta.")
    p3: ManualBetaParameters | None = Field(None, description="Manual only: p3's Beta.")
    p0: ManualBetaParameters | None = Field(None, description="Manual only: p0's Beta.")
    per_state: PerStateStrength | None = Field(
        None,
        description="Manual only, optional: the per_state family's shrinkage (a fleet prior "
        "fits it). Without it the per_state family prices each row at its own MLE.",
    )
    min_vehicles: int = Field(
        20,
        ge=2,
        le=1_000_000,
        description="Fleet only: the fewest vehicles with data a part needs (default 20); "
        "the per_state strengths need as many (vehicle, row) units, or are left out.",
    )
    activate: bool = Field(False, description="Make it the tenant's active prior at once.")

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"source": "fleet", "activate": True},
                {
                    "source": "manual",
                    "gamma": {"a": 3.0, "b": 7.0},
                    "theta": {"a": 2.0, "b": 4.0},
                    "p3": {"a": 2.0, "b": 1998.0},
                    "p0": {"a": 90.0, "b": 10.0},
                    "activate": False,
                },
            ]
        },
    )

    @model_validator(mode="after")
    def _parts_as_the_source_says(self) -> PriorRequest:
        given = [name for name in ("gamma", "theta", "p3", "p0") if getattr(self, name)]
        if self.source == "manual" and len(given) < 4:
            missing = sorted({"gamma", "theta", "p3", "p0"} - set(given))
            raise ValueError(f"a manual prior gives every part: {', '.join(missing)} missing")
        if self.per_state is not None:
            given.append("per_state")
        if self.source == "fleet" and given:
            raise ValueError(f"a fleet prior is fitted, not given: drop {', '.join(given)}")
        return self


class PartVehicles(BaseModel):
    """Per part, the vehicles with data for it that the fit used."""

    gamma: int = Field(description="Vehicles with a deviation or an intended move.")
    theta: int = Field(description="Vehicles with an error or a delay.")
    p3: int = Field(description="Vehicles with a move out of free driving.")
    p0: int = Field(description="Vehicles with a free-driving frame that does not end a trip.")


class PartCapped(BaseModel):
    """Per part, whether the fit's concentration a + b ran to the cap of 10^6 (the vehicles
    look alike for that part, and its prior is as narrow as the cap allows)."""

    gamma: bool = Field(description="gamma's fit is at the cap.")
    theta: bool = Field(description="theta's fit is at the cap.")
    p3: bool = Field(description="p3's fit is at the cap.")
    p0: bool = Field(description="p0's fit is at the cap.")


class PriorBalance(BaseModel):
    """What a fleet prior prices a new vehicle at against what the fleet's vehicles cost in the
    long run, measured without the prior (docs/model.md, section 10, "Balance")."""

    predictive_mean_h0: float = Field(
        description="E[h0] of a vehicle with no data under the prior: what a new vehicle is "
        "priced at (accidents per trip)."
    )
    fleet_mean_h0: float = Field(
        description="The fleet's long-run mean h0: over its vehicles of at least min_trips "
        "trips, each vehicle's own estimate (bias-corrected), one vehicle one weight."
    )
    fleet_mean_standard_error: float = Field(description="The standard error of fleet_mean_h0.")
    fleet_mean_low: float = Field(
        description="The lower end of fleet_mean_h0's 95% interval (a bootstrap-t over the "
        "vehicles: h0 is skewed across a fleet, so the interval is too)."
    )
    fleet_mean_high: float = Field(description="The upper end of that interval.")
    ratio: float = Field(
        description="predictive_mean_h0 / fleet_mean_h0: 1 for a prior that prices a new "
        "vehicle at what the fleet costs; above 1, new vehicles are overcharged."
    )
    ratio_low: float = Field(description="The ratio at the interval's upper end.")
    ratio_high: float | None = Field(
        description="The ratio at the interval's lower end; null where that end is 0."
    )
    vehicles: int = Field(description="The vehicles fleet_mean_h0 was measured on.")
    min_trips: int = Field(description="The trips a vehicle needed to be measured on.")


class FleetDispersion(DispersionOut):
    """A part's between-trip dispersion pooled over the fleet's vehicles, each about its own
    rate (docs/model.md, section 10, "Between-trip dispersion"): Q and its moments summed over
    them, one rho for all."""

    vehicles: int = Field(
        description="The vehicles it was measured on: those whose part has trials in two or "
        "more trips and a rate strictly between 0 and 1."
    )


class PriorBetweenTrips(BaseModel):
    """Per part, the fleet's between-trip dispersion (null where no vehicle's trips say
    anything of it). Where its test rejects at 1%, the prior prices with its rho
    (`trip_correlation`)."""

    gamma: FleetDispersion | None = Field(description="gamma = alpha + beta's.")
    theta: FleetDispersion | None = Field(description="theta = alpha / gamma's.")
    p0: FleetDispersion | None = Field(description="p0's.")


class PartTripCorrelation(Strict):
    """The between-trip correlation a fleet prior prices a part with (docs/model.md,
    section 10, "Between-trip dispersion")."""

    rho: float = Field(
        ge=0,
        le=1,
        description="The correlation of two trials of one trip: a vehicle's trials of the part "
        "count as T / (1 + (S2 / T - 1) rho), S2 the sum of its trips' trials squared.",
    )
    trials_per_trip: float = Field(
        ge=1,
        description="The fleet's pooled S2 / T: the trip size assumed for trials that came "
        "without recorded trips (state counts).",
    )


class PriorTripCorrelation(Strict):
    """Per part, the between-trip correlation the prior prices with; null: none (rho = 0)."""

    gamma: PartTripCorrelation | None = Field(None, description="gamma = alpha + beta's.")
    theta: PartTripCorrelation | None = Field(None, description="theta = alpha / gamma's.")
    p0: PartTripCorrelation | None = Field(None, description="p0's.")


class PriorOut(PriorParts):
    """A stored prior."""

    prior_id: str = Field(description="The prior's id.")
    version: int = Field(description="1 for the tenant's first prior; every new one adds one.")
    active: bool = Field(description="Whether quotes of the tenant use it now.")
    source: Literal["fleet", "manual"] = Field(description="Fitted from the fleet, or by hand.")
    created_at: datetime = Field(description="When it was made (UTC).")
    config: ResolvedStateSpace = Field(
        description="The state space it was made under: it serves only vehicles under it."
    )
    n_vehicles: PartVehicles | None = Field(
        description="Vehicles with data per part (fleet fits; null for a manual prior)."
    )
    capped: PartCapped | None = Field(
        description="Per part, whether the fit hit the concentration cap (null: manual)."
    )
    per_state: PerStateStrength | None = Field(
        None,
        description="The per_state family's shrinkage strengths: fitted for a fleet prior "
        "(null when the fleet has too few vehicles with data in two or more rows), given or "
        "null for a manual one.",
    )
    per_state_fit: PerStateFit | None = Field(
        None, description="How the fleet's strengths were fitted (null: manual or none)."
    )
    between_trips: PriorBetweenTrips | None = Field(
        None,
        description="A fleet prior's between-trip dispersion of its vehicles' recorded trips "
        "(null for a manual prior, a fleet whose trips say nothing of it, e.g. one fed by "
        "state counts only, and older priors).",
    )
    trip_correlation: PriorTripCorrelation | None = Field(
        None,
        description="The between-trip correlations the prior prices with: a fleet prior's, "
        "for each part whose pooled dispersion test rejects at 1% (null when none does, for "
        "a manual prior and for priors made before model 1.2.0: rho = 0).",
    )
    balance: PriorBalance | None = Field(
        None,
        description="A fleet prior's balance (null for a manual prior, for a fleet with "
        "fewer than 30 vehicles of 20 or more trips or whose estimates do not spread, and "
        "for a prior made before balance was reported).",
    )

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "prior_id": "pr_6f1c2d3e4a5b60718293a4b5c6d7e8f9",
                    "version": 3,
                    "active": True,
                    "source": "fleet",
                    "created_at": "2026-12-18T09:30:00Z",
                    "config": {
                        "frame_period_s": 0.1,
                        "detect_s": 5.0,
                        "deadline_s": 1.0,
                        "n_intervals": 8,
                        "conflict_state": 4,
                        "sigma_s": 0.5,
                    },
                    "gamma": {"a": 2.9, "b": 6.6},
                    "theta": {"a": 4.1, "b": 7.9},
                    "p3": {"a": 35.2, "b": 11800.0},
                    "p0": {"a": 310.0, "b": 41.0},
                    "n_vehicles": {"gamma": 412, "theta": 398, "p3": 415, "p0": 415},
                    "capped": {"gamma": False, "theta": False, "p3": False, "p0": False},
                    "per_state": {"gamma": 48.0, "theta": 21.5},
                    "per_state_fit": {
                        "gamma_units": 2870,
                        "theta_units": 2455,
                        "gamma_capped": False,
                        "theta_capped": False,
                    },
                }
            ]
        }
    )


class PartPosterior(BaseModel):
    """One part of a vehicle's credibility: its estimate, the prior's, the posterior's, Z."""

    successes: int = Field(description="The vehicle's k (e.g. A+B+M for gamma).")
    trials: int = Field(description="The vehicle's n (e.g. A+B+M+N for gamma).")
    estimate: float | None = Field(description="k / n, the vehicle's own; null when n = 0.")
    prior_mean: float = Field(description="a / (a + b) of the prior.")
    effective_trials: float = Field(
        description="The trials n_eff the posterior and Z use: n, discounted where the prior "
        "has a between-trip correlation for the part (k is discounted by the same factor)."
    )
    trials_without_trips: int = Field(
        description="Of n, the trials not in the vehicle's recorded trips (state counts, or a "
        "profile fitted before model 1.2.0): discounted at the fleet's trials per trip."
    )
    posterior: BetaParameters = Field(
        description="Beta(a + k n_eff / n, b + (n - k) n_eff / n): Beta(a + k, b + n - k) "
        "without a correlation."
    )
    posterior_mean: float = Field(description="Z estimate + (1 - Z) prior_mean.")
    z: float = Field(description="Credibility factor n_eff / (n_eff + a + b).")


class ProfileCredibility(BaseModel):
    """A profile read under the tenant's active prior (computed when read, never stored)."""

    prior_id: str = Field(description="The prior it was computed for.")
    prior_version: int = Field(description="That prior's version.")
    gamma: PartPosterior
    theta: PartPosterior
    p3: PartPosterior
    p0: PartPosterior
    h0_mle: float | None = Field(description="h0 at the MLE (null where not identifiable).")
    h0_prior: float = Field(description="E[h0] under the prior alone: a vehicle with no data.")
    h0_posterior_mean: float = Field(description="E[h0] under the posterior, the quote's basis.")
    h0_numerical_error: float = Field(
        description="Relative numerical error of h0_posterior_mean: below 0.01 but where the "
        "posterior is too extreme for its bounded rule (docs/model.md, section 10)."
    )


class PriorJobOut(BaseModel):
    """A fleet prior being fitted by the batch workers: POST /v1/priors answers with one when
    the tenant has more vehicles than a request fits. Poll it until it has ended, then read
    the prior it made."""

    job_id: str = Field(description="The job's id.")
    status: Literal["queued", "running", "succeeded", "failed"] = Field(
        description="queued, running, succeeded or failed."
    )
    vehicles: int = Field(description="The tenant's vehicles when the job was queued.")
    prior_id: str | None = Field(
        description="The prior it made, once it has succeeded (GET /v1/priors/{prior_id}); "
        "null before, or if it failed."
    )
    error: str | None = Field(
        description="Why it failed (the fleet cannot give a prior: too few vehicles with data "
        "for a part, say); null unless it failed."
    )
    attempts: int = Field(
        description="How many times a worker has started it (once, unless a worker died)."
    )
    created_at: datetime = Field(description="When it was queued (UTC).")
    started_at: datetime | None = Field(description="When a worker first started it.")
    finished_at: datetime | None = Field(description="When it ended.")
