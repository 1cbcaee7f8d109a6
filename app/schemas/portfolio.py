"""A tenant's book at a glance: its vehicles, the frequencies their latest quotes state, the basis
they were priced on, and the balance of what it prices with (docs/service.md, The portfolio)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from app.schemas.calibrations import CalibrationBalance
from app.schemas.priors import PriorBalance


class FrequencyDistribution(BaseModel):
    """The quoted frequencies per unit of one exposure basis over the vehicles whose latest
    quote states it, one vehicle one weight. Quantiles are numpy's default (linear) definition
    over the exact stored values: the value at rank (n - 1) p of the sorted n, interpolated
    between its neighbours."""

    vehicles: int = Field(description="Vehicles whose latest quote states this basis.")
    vehicles_with_frequency: int = Field(
        description="Of them, those whose quote states a frequency (an exposure of 0 states "
        "none: they are left out of the figures below)."
    )
    mean: float | None = Field(
        description="The mean frequency (claims per trip, or per driving hour); null when no "
        "vehicle states one."
    )
    q05: float | None = Field(description="5% quantile (null: none).")
    q25: float | None = Field(description="25% quantile.")
    q50: float | None = Field(description="Median.")
    q75: float | None = Field(description="75% quantile.")
    q95: float | None = Field(description="95% quantile.")


class PortfolioFrequency(BaseModel):
    """The distribution per exposure basis: a quote's frequency is per trip or per driving hour,
    which do not mix, so each basis has its own (null: no vehicle's latest quote states it)."""

    trips: FrequencyDistribution | None = Field(
        description="Latest quotes with an exposure in trips: expected claims per trip."
    )
    hours: FrequencyDistribution | None = Field(
        description="Latest quotes with an exposure in driving hours: expected claims per "
        "driving hour."
    )


class PricedOn(BaseModel):
    """How the vehicles' latest quotes were priced: on the posterior under a prior, or on the
    vehicle's own MLE (each quote's `basis`)."""

    posterior_mean: int = Field(description="Latest quotes priced on posterior_mean.")
    mle: int = Field(description="Latest quotes priced on the mle.")
    posterior_mean_share: float | None = Field(
        description="posterior_mean over the vehicles quoted (null: none is)."
    )
    mle_share: float | None = Field(description="mle over the vehicles quoted (null: none is).")


class PortfolioPrior(BaseModel):
    """The prior quotes use now, and its balance as it reports it."""

    prior_id: str = Field(description="The active prior.")
    version: int = Field(description="Its version.")
    balance: PriorBalance | None = Field(
        description="Its balance (null where it reports none: a manual prior, a small fleet, an "
        "older prior)."
    )


class PortfolioCalibration(BaseModel):
    """The calibration quotes use now, and its balance as it reports it."""

    calibration_id: str = Field(description="The active calibration.")
    version: int = Field(description="Its version.")
    stale: bool = Field(
        description="It was fitted under another prior or model family than quotes use now."
    )
    balance: CalibrationBalance | None = Field(
        description="Its balance (null for a calibration made before it was reported)."
    )


class PortfolioOut(BaseModel):
    """The tenant's book: its vehicles, what their latest stored quotes say (as issued, never
    recomputed), and the balance of the active prior and calibration."""

    vehicles: int = Field(description="The tenant's vehicles.")
    vehicles_with_profile: int = Field(description="Of them, those with a profile.")
    vehicles_quoted: int = Field(description="Of them, those with a stored quote.")
    exposure_basis: Literal["trips", "hours", "mixed"] | None = Field(
        description="The exposure the vehicles' latest quotes state: trips, hours, or mixed "
        "when some state each (then read `frequency` per basis); null when none is quoted."
    )
    frequency: PortfolioFrequency = Field(
        description="The quoted frequency per unit of exposure over the vehicles, by each "
        "one's latest quote."
    )
    priced_on: PricedOn = Field(description="The basis the vehicles' latest quotes were priced on.")
    new_vehicle_quotes: int = Field(
        description="Quotes issued with new_vehicle for a vehicle id the tenant did not have: "
        "priced at the prior (posterior_mean with no data) and stored with no vehicle, so they "
        "are counted here and in none of the figures above."
    )
    prior: PortfolioPrior | None = Field(description="The active prior (null: quotes use the mle).")
    calibration: PortfolioCalibration | None = Field(
        description="The active calibration (null: none)."
    )

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "vehicles": 1200,
                    "vehicles_with_profile": 1180,
                    "vehicles_quoted": 1102,
                    "exposure_basis": "trips",
                    "frequency": {
                        "trips": {
                            "vehicles": 1102,
                            "vehicles_with_frequency": 1102,
                            "mean": 0.000412,
                            "q05": 0.0000481,
                            "q25": 0.000121,
                            "q50": 0.000265,
                            "q75": 0.000503,
                            "q95": 0.00131,
                        },
                        "hours": None,
                    },
                    "priced_on": {
                        "posterior_mean": 1090,
                        "mle": 12,
                        "posterior_mean_share": 0.98911,
                        "mle_share": 0.01089,
                    },
                    "new_vehicle_quotes": 37,
                    "prior": {
                        "prior_id": "pr_6f1c2d3e4a5b60718293a4b5c6d7e8f9",
                        "version": 3,
                        "balance": None,
                    },
                    "calibration": {
                        "calibration_id": "cal_9bf7e38ac1193e60f9f2d7e242bff883",
                        "version": 1,
                        "stale": False,
                        "balance": {
                            "new_vehicle_h0": 0.00351,
                            "new_vehicle_claims_per_trip": 0.001449,
                            "average_vehicle_claims_per_trip": 0.001275,
                            "ratio": 1.1365,
                            "cv_actual_over_expected": 0.9812,
                            "vehicles": 60,
                        },
                    },
                }
            ]
        }
    )
