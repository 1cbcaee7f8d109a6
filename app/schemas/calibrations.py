"""Calibrations to claims experience (docs/model.md, section 11)."""

from __future__ import annotations

from datetime import date, datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from app.schemas.common import ModelFamily, StoredIdentifier, Strict
from app.schemas.profiles import Interval
from app.schemas.quotes import CurrencyCode

#: The most claim rows one calibration takes.
MAX_CLAIM_ROWS = 1_000_000

#: The most unknown vehicle ids a calibration lists (the first in sorted order); all are
#: counted in `unknown_vehicles_count`. A million rows of unknown ids had made 56 MB answers.
MAX_UNKNOWN_VEHICLES_LISTED = 100
#: The most excluded vehicles a calibration lists (the first in the rows' order); all are
#: counted in `excluded_vehicles_count`. A tenant whose million vehicles have no h0 would
#: otherwise store, cache and answer a million reasons.
MAX_EXCLUDED_VEHICLES_LISTED = 100


class ClaimRow(Strict):
    """One vehicle's claims experience over one period."""

    vehicle_id: StoredIdentifier = Field(description="The vehicle, as its data were posted.")
    period_start: date = Field(description="First day of the period.")
    period_end: date = Field(description="Last day of the period (not before its start).")
    exposure_trips: float | None = Field(
        None, ge=0, allow_inf_nan=False, description="Exposure in trips."
    )
    exposure_hours: float | None = Field(
        None,
        ge=0,
        allow_inf_nan=False,
        description="Exposure in driving hours (turned into trips by the vehicle's expected "
        "trip length).",
    )
    claim_count: int = Field(ge=0, le=2**31 - 1, description="Claims in the period.")
    claim_amounts: list[float] | None = Field(
        None,
        max_length=100_000,
        description="The claims' amounts in the calibration's currency (each > 0), for the "
        "severity fit; when given, one per claim.",
    )

    @model_validator(mode="after")
    def _consistent(self) -> ClaimRow:
        if (self.exposure_trips is None) == (self.exposure_hours is None):
            raise ValueError("give exactly one of exposure_trips and exposure_hours")
        if self.period_end < self.period_start:
            raise ValueError("period_end is before period_start")
        exposure = self.exposure_trips if self.exposure_trips is not None else self.exposure_hours
        if exposure == 0 and self.claim_count > 0:
            raise ValueError("claims need exposure: the exposure is 0 and claim_count > 0")
        if self.claim_amounts is not None:
            if len(self.claim_amounts) != self.claim_count:
                raise ValueError(
                    f"claim_amounts has {len(self.claim_amounts)} amounts for "
                    f"{self.claim_count} claims"
                )
            if not all(amount > 0 and amount < float("inf") for amount in self.claim_amounts):
                raise ValueError("every claim amount must be a finite number > 0")
        return self


class CalibrationRequest(Strict):
    """Claims experience to calibrate the tenant's frequency and severity on."""

    currency: CurrencyCode
    rows: list[ClaimRow] = Field(
        min_length=1, max_length=MAX_CLAIM_ROWS, description="One row per vehicle and period."
    )
    model: Literal["proportional", "elastic"] = Field(
        "proportional",
        description="Which fit quotes use: proportional E[N] = kappa mu, or elastic "
        "log E[N] = log exposure + log kappa + b log h0.",
    )
    activate: bool = Field(False, description="Make it the tenant's active calibration at once.")

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "currency": "EUR",
                    "model": "proportional",
                    "activate": True,
                    "rows": [
                        {
                            "vehicle_id": "VIN-5YJ3E1EA7KF000001",
                            "period_start": "2025-01-01",
                            "period_end": "2025-12-31",
                            "exposure_trips": 1450,
                            "claim_count": 1,
                            "claim_amounts": [3810.5],
                        },
                        {
                            "vehicle_id": "VIN-5YJ3E1EA7KF000002",
                            "period_start": "2025-01-01",
                            "period_end": "2025-12-31",
                            "exposure_hours": 380,
                            "claim_count": 0,
                        },
                    ],
                }
            ]
        },
    )


class ProportionalOut(BaseModel):
    """E[N] = kappa mu, mu = trips x h0 (closed form)."""

    kappa: float = Field(description="Claims per chain accident: sum N / sum mu.")
    kappa_ci95: Interval = Field(description="Exact (Garwood) Poisson interval.")
    deviance: float = Field(description="Poisson deviance.")
    aic: float = Field(description="Akaike's information criterion.")
    cv_deviance: float | None = Field(
        description="5-fold cross-validated deviance, folds by vehicle (null: too few)."
    )
    cv_actual_over_expected: float | None = Field(
        None,
        description="Out of fold, the claims over their predictions by the fits without "
        "each vehicle's fold: whether the model prices vehicles it was not fitted to at what "
        "they claim (in sample it is 1 by construction); null for calibrations made before "
        "it was reported.",
    )


class ElasticOut(BaseModel):
    """log E[N] = log exposure + log kappa + b log h0 (Poisson GLM)."""

    kappa: float = Field(description="exp of the intercept.")
    b: float = Field(description="Elasticity of claims in h0 (1: proportional).")
    b_se: float = Field(description="Standard error of b.")
    b_ci95: Interval = Field(description="Wald interval of b.")
    p_value_b_equals_1: float = Field(description="Likelihood-ratio test of b = 1.")
    deviance: float = Field(description="Poisson deviance.")
    aic: float = Field(description="Akaike's information criterion.")
    cv_deviance: float | None = Field(description="Cross-validated deviance (null: too few).")
    cv_actual_over_expected: float | None = Field(
        None, description="Out-of-fold claims over predictions (null: too few, or older)."
    )


class BaselineOut(BaseModel):
    """log E[N] = log exposure + c: exposure only, no telemetry."""

    rate_per_trip: float = Field(description="Claims per trip: sum N / sum trips.")
    deviance: float = Field(description="Poisson deviance.")
    aic: float = Field(description="Akaike's information criterion.")
    cv_deviance: float | None = Field(description="Cross-validated deviance (null: too few).")
    cv_actual_over_expected: float | None = Field(
        None, description="Out-of-fold claims over predictions (null: too few, or older)."
    )


class ValidationGroup(BaseModel):
    """One group of vehicles sorted by predicted claims per unit exposure."""

    exposure: float = Field(description="Trips of the group.")
    actual: float = Field(description="Claims observed.")
    expected: float = Field(description="Claims the quoted model expects.")
    actual_over_expected: float | None = Field(description="Null when none is expected.")


class ValidationOut(BaseModel):
    """How well the model orders and scales the claims."""

    groups: list[ValidationGroup] = Field(
        description="Ten groups of as equal exposure as whole vehicles allow (five below 50 "
        "vehicles), lowest predicted rate first."
    )
    gini: float = Field(description="Gini index of the ordered Lorenz curve.")


class SeverityOut(BaseModel):
    """Claim severity by Gamma maximum likelihood."""

    mean: float = Field(description="Mean claim, in the calibration's currency.")
    mean_ci95: Interval = Field(description="95% interval of the mean.")
    cv: float = Field(description="Coefficient of variation, 1 / sqrt(shape).")
    cv_ci95: Interval = Field(description="95% interval of the cv.")
    shape: float = Field(description="Gamma shape.")
    scale: float = Field(description="Gamma scale.")
    n_claims: int = Field(description="Amounts fitted on.")


class CalibrationBalance(BaseModel):
    """What the calibration prices a new vehicle at against what it prices its average vehicle
    at, in claims per trip under the claim model quotes use (kappa h0^b; docs/service.md,
    Priors, calibrations and the quote's basis). Claims in hours of driving were fitted as
    trips (each vehicle's expected trip length), so every figure here is per trip."""

    new_vehicle_h0: float | None = Field(
        description="E[h0] of a vehicle with no data under the prior the calibration used, "
        "at the prior's state space and no traffic given: the accidents per trip a "
        "new-vehicle quote without traffic is priced at. Null on the mle basis: without a "
        "prior a new vehicle has no h0."
    )
    new_vehicle_claims_per_trip: float | None = Field(
        description="kappa x new_vehicle_h0^b: the claims per trip the calibration prices a "
        "new vehicle at (null with new_vehicle_h0)."
    )
    average_vehicle_claims_per_trip: float = Field(
        description="The mean over the calibration's vehicles (those fitted on) of each one's "
        "calibrated claims per trip, kappa h0^b at the h0 it was fitted by, one vehicle one "
        "weight."
    )
    ratio: float | None = Field(
        description="new_vehicle_claims_per_trip / average_vehicle_claims_per_trip: 1 where a "
        "new vehicle is priced as the average vehicle of the calibration; above 1, new "
        "vehicles cost more than the average one. Null where the new vehicle's figure is."
    )
    cv_actual_over_expected: float | None = Field(
        description="The out-of-fold actual over expected of the model quotes use (its "
        "cv_actual_over_expected): whether it prices vehicles it was not fitted to at what "
        "they claim. Null where that is (no claims in a training set)."
    )
    vehicles: int = Field(description="The vehicles averaged: those fitted on.")


class ExcludedVehicle(BaseModel):
    """A vehicle left out of the fit, and why."""

    vehicle_id: str = Field(description="The vehicle.")
    reason: str = Field(description="Why it was left out.")


class CalibrationOut(BaseModel):
    """A stored calibration."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "calibration_id": "cal_9bf7e38ac1193e60f9f2d7e242bff883",
                    "version": 1,
                    "active": True,
                    "stale": False,
                    "created_at": "2026-12-18T10:00:00Z",
                    "currency": "EUR",
                    "model": "proportional",
                    "basis": "posterior_mean",
                    "prior_id": "pr_0c5663ea9e5457a7dea89f96f376264f",
                    "model_family": "paper",
                    "n_rows": 60,
                    "n_vehicles": 60,
                    "proportional": {
                        "kappa": 0.4128,
                        "kappa_ci95": {"low": 0.3324, "high": 0.5068},
                        "deviance": 39.14,
                        "aic": 111.42,
                        "cv_deviance": 40.62,
                    },
                    "elastic": {
                        "kappa": 0.3458,
                        "b": 0.9635,
                        "b_se": 0.1119,
                        "b_ci95": {"low": 0.7442, "high": 1.1829},
                        "p_value_b_equals_1": 0.7472,
                        "deviance": 39.04,
                        "aic": 113.31,
                        "cv_deviance": 41.93,
                    },
                    "baseline": {
                        "rate_per_trip": 0.001275,
                        "deviance": 203.98,
                        "aic": 276.25,
                        "cv_deviance": 210.30,
                    },
                    "validation": {
                        "groups": [
                            {
                                "exposure": 6793.0,
                                "actual": 5.0,
                                "expected": 5.39,
                                "actual_over_expected": 0.928,
                            }
                        ],
                        "gini": 0.6956,
                    },
                    "severity": {
                        "mean": 4585.57,
                        "mean_ci95": {"low": 3935.18, "high": 5343.47},
                        "cv": 0.7445,
                        "cv_ci95": {"low": 0.6511, "high": 0.8512},
                        "shape": 1.8043,
                        "scale": 2541.52,
                        "n_claims": 91,
                    },
                    "unknown_vehicles": [],
                    "unknown_vehicles_count": 0,
                    "excluded_vehicles": [],
                    "excluded_vehicles_count": 0,
                    "balance": {
                        "new_vehicle_h0": 0.00351,
                        "new_vehicle_claims_per_trip": 0.001449,
                        "average_vehicle_claims_per_trip": 0.001275,
                        "ratio": 1.1365,
                        "cv_actual_over_expected": 0.9812,
                        "vehicles": 60,
                    },
                }
            ]
        }
    )

    calibration_id: str = Field(description="The calibration's id.")
    version: int = Field(description="1 for the tenant's first; every new one adds one.")
    active: bool = Field(description="Whether quotes use it now.")
    stale: bool = Field(
        description="It was fitted under another prior than the one active now, or another "
        "model family than the tenant's: fit a new one."
    )
    created_at: datetime = Field(description="When it was fitted (UTC).")
    currency: str = Field(description="The currency of the claim amounts and the severity.")
    model: Literal["proportional", "elastic"] = Field(description="The fit quotes use.")
    basis: Literal["posterior_mean", "mle"] = Field(description="The h0 regressed on.")
    prior_id: str | None = Field(description="The prior of that basis (null: the MLE).")
    model_family: ModelFamily = Field(description="The model family of that basis.")
    n_rows: int = Field(description="Claim rows fitted on.")
    n_vehicles: int = Field(description="Vehicles fitted on.")
    proportional: ProportionalOut
    elastic: ElasticOut
    baseline: BaselineOut
    validation: ValidationOut
    severity: SeverityOut | None = Field(description="Null without claim amounts.")
    unknown_vehicles: list[str] = Field(
        description="Rows' vehicles the tenant does not have: the first "
        f"{MAX_UNKNOWN_VEHICLES_LISTED:,} in sorted order (unknown_vehicles_count counts all)."
    )
    unknown_vehicles_count: int = Field(
        description="How many of the rows' vehicles the tenant does not have."
    )
    excluded_vehicles: list[ExcludedVehicle] = Field(
        description="Known vehicles left out of the fit (h0 = 0, or no profile): the first "
        f"{MAX_EXCLUDED_VEHICLES_LISTED:,} in the rows' order (excluded_vehicles_count counts "
        "all)."
    )
    excluded_vehicles_count: int = Field(
        description="How many known vehicles were left out of the fit."
    )
    balance: CalibrationBalance | None = Field(
        None,
        description="A new vehicle's calibrated claims per trip against the average "
        "vehicle's, and the out-of-fold balance of the model quotes use (null for "
        "calibrations made before it was reported).",
    )

    @model_validator(mode="before")
    @classmethod
    def _listed_and_counted(cls, data: Any) -> Any:
        """At most MAX_UNKNOWN_VEHICLES_LISTED unknown ids and MAX_EXCLUDED_VEHICLES_LISTED
        excluded vehicles, and their counts: a calibration stored before a count existed
        (stored ones never change) listed every one, so its count is its list's length and
        its answer lists the first of them."""
        if not isinstance(data, dict):
            return data
        for listed, counted, most in (
            ("unknown_vehicles", "unknown_vehicles_count", MAX_UNKNOWN_VEHICLES_LISTED),
            ("excluded_vehicles", "excluded_vehicles_count", MAX_EXCLUDED_VEHICLES_LISTED),
        ):
            if listed not in data:
                continue
            found = data[listed]
            if counted in data and len(found) <= most:
                continue
            data = {**data, listed: found[:most], counted: data.get(counted, len(found))}
        return data
