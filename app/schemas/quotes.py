"""Quotes: a premium for a vehicle, from its latest profile, persisted as issued."""

from __future__ import annotations

import math
from collections.abc import Mapping
from datetime import datetime
from types import MappingProxyType
from typing import Annotated, Literal

import iso4217
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator, model_validator

from app.schemas.common import Density, ModelFamily, Probability, StoredIdentifier, Strict
from models import MAX_DENSITY_VEH_PER_KM, SHARE_TOLERANCE

#: The currencies a quote can be priced in, by ISO 4217 code, with the number of decimal digits
#: of their minor unit (JPY 0, EUR 2, KWD 3, CLF 4), as the ISO 4217 table shipped by the
#: `iso4217` package gives them (not CLDR's digits, which differ on purpose for some, e.g. IQD).
#: Codes whose minor unit ISO 4217 gives as "N.A." are left out: the precious metals (XAU, XAG,
#: XPD, XPT), the SDR (XDR), the bond-market and other units of account (XBA to XBD, XSU, XUA),
#: the test code XTS and "no currency" XXX. No premium is paid in them and they have no minor
#: unit to round the money fields to, so a quote in one is refused like an unknown code.
MINOR_UNIT_DIGITS: Mapping[str, int] = MappingProxyType(
    {
        currency.code: digits
        for currency in iso4217.Currency
        if (digits := currency.exponent) is not None
    }
)


def _priceable_currency(code: str) -> str:
    """The one rule for a quote's currency: a code of MINOR_UNIT_DIGITS."""
    if code in MINOR_UNIT_DIGITS:
        return code
    try:
        iso4217.Currency(code)
    except ValueError:
        raise ValueError(f"{code!r} is not an ISO 4217 currency code") from None
    raise ValueError(
        f"{code!r} has no minor unit in ISO 4217 (a precious metal, a unit of account, a test "
        "code or no currency): a premium cannot be stated in it"
    )


CurrencyCode = Annotated[
    str,
    Field(
        pattern=r"^[A-Z]{3}$",
        description="ISO 4217 alphabetic code, checked against the ISO 4217 table: an unknown "
        "code is refused, and so is one without a minor unit (XAU, XDR, XTS, XXX and the other "
        "precious metals and units of account). Money fields are rounded to its minor unit "
        "(JPY 0 digits, EUR 2, KWD 3, CLF 4).",
    ),
    AfterValidator(_priceable_currency),
]
"""A currency a quote can be priced in (see MINOR_UNIT_DIGITS)."""


class Exposure(Strict):
    """How much the vehicle drives in a year: trips, or driving hours."""

    trips_per_year: float | None = Field(
        None, ge=0, allow_inf_nan=False, description="Trips per year."
    )
    driving_hours_per_year: float | None = Field(
        None,
        ge=0,
        allow_inf_nan=False,
        description="Converted to trips through the expected trip length.",
    )

    @model_validator(mode="after")
    def _one(self) -> Exposure:
        if (self.trips_per_year is None) == (self.driving_hours_per_year is None):
            raise ValueError("give exactly one of trips_per_year and driving_hours_per_year")
        return self


class TrafficItem(Strict):
    """A share of the trips driven in given traffic (density, or flow and speed)."""

    share: Probability = Field(description="Fraction of trips; shares sum to 1.")
    density_veh_per_km: Density | None = Field(None, description="Traffic density k, veh/km.")
    flow_veh_per_h: float | None = Field(
        None, ge=0, allow_inf_nan=False, description="Flow q; density k = q / speed_km_per_h."
    )
    speed_km_per_h: float | None = Field(
        None, gt=0, allow_inf_nan=False, description="Traffic speed v for the flow, km/h."
    )

    @model_validator(mode="after")
    def _one(self) -> TrafficItem:
        if (self.density_veh_per_km is None) == (self.flow_veh_per_h is None):
            raise ValueError("give exactly one of density_veh_per_km and flow_veh_per_h")
        if self.flow_veh_per_h is not None and self.speed_km_per_h is None:
            raise ValueError("flow_veh_per_h needs speed_km_per_h")
        if self.density > MAX_DENSITY_VEH_PER_KM:
            raise ValueError(f"flow / speed gives a density above {MAX_DENSITY_VEH_PER_KM:g}")
        return self

    @property
    def density(self) -> float:
        """Density in veh/km."""
        if self.density_veh_per_km is not None:
            return self.density_veh_per_km
        assert self.flow_veh_per_h is not None
        assert self.speed_km_per_h is not None
        return self.flow_veh_per_h / self.speed_km_per_h


class Severity(Strict):
    """Claim severity: mean and coefficient of variation, in the quote's currency."""

    mean: float = Field(ge=0, allow_inf_nan=False, description="Mean claim, currency units.")
    cv: float = Field(
        0.0,
        ge=0,
        allow_inf_nan=False,
        description="Coefficient of variation of a claim (sd / mean).",
    )


class Pricing(Strict):
    """Premium principle and loadings."""

    principle: Literal["expected_value", "standard_deviation", "variance"] = Field(
        "expected_value",
        description="The risk premium from the annual loss S: expected_value: (1 + loading) "
        "E[S]; standard_deviation: E[S] + loading sd(S); variance: E[S] + loading Var(S).",
    )
    loading: float = Field(
        0.0,
        ge=0,
        allow_inf_nan=False,
        description="The principle's risk loading (not theta = alpha / gamma of the prior): "
        "for expected_value a fraction of E[S] (0.1 adds 10%); for standard_deviation the "
        "number of standard deviations of S added; for variance the price of a unit of "
        "Var(S), per currency unit (Var(S) is in currency units squared, so 1e-4 in EUR "
        "adds 0.0001 x Var(S) euros).",
    )
    expense_ratio: float = Field(
        0.0, ge=0, lt=1, allow_inf_nan=False, description="Gross = risk premium / (1 - ratio)."
    )
    claims_per_crash: float | None = Field(
        None,
        ge=0,
        allow_inf_nan=False,
        description="Claims per chain accident, kappa. Default: the active calibration's, "
        "else 1. A quote echoes the value it used.",
    )
    basis: Literal["posterior_mean", "mle"] | None = Field(
        None,
        description="The frequency basis: posterior_mean, E[h0] under the vehicle's posterior "
        "(the Bayes premium; needs an active prior made under the vehicle's state space), or "
        "mle, h0 at the vehicle's own estimate. Default: posterior_mean where the active prior "
        "serves the vehicle, else mle. A quote echoes the basis it used.",
    )


class Overrides(Strict):
    """What-if parameters, e.g. a lower alpha after an autopilot upgrade."""

    alpha: Probability | None = Field(None, description="Error probability to use instead.")
    beta: Probability | None = Field(None, description="Delay probability to use instead.")
    conflict_state: int | None = Field(None, ge=1, description="Another conflict state c.")
    conflict_threshold_s: float | None = Field(
        None, gt=0, allow_inf_nan=False, description="Another conflict threshold, seconds."
    )


class QuoteRequest(Strict):
    """Everything a quote depends on besides the vehicle's profile."""

    vehicle_id: StoredIdentifier = Field(description="The vehicle to price.")
    currency: CurrencyCode
    exposure: Exposure
    traffic: list[TrafficItem] | None = Field(
        None,
        min_length=1,
        max_length=100,
        description="Traffic profile; default: all trips at the profile's reference density.",
    )
    severity: Severity | None = Field(
        None,
        description="Claim severity, in the quote's currency. May be omitted when the tenant "
        "has an active calibration with claim amounts in that currency: its Gamma fit is used "
        "(a quote in another currency than the calibration's must give its own). A quote "
        "echoes the severity it used.",
    )
    pricing: Pricing = Field(default_factory=Pricing)
    overrides: Overrides | None = Field(None, description="What-if parameters.")
    new_vehicle: bool = Field(
        False,
        description="Price a vehicle id not yet seen at the tenant's active prior, creating "
        "nothing (without it an unknown vehicle is a 404). For a known vehicle it changes "
        "nothing.",
    )

    @field_validator("traffic")
    @classmethod
    def _shares_sum_to_one(cls, traffic: list[TrafficItem] | None) -> list[TrafficItem] | None:
        """The traffic's shares are fractions of trips: they sum to 1 (within the models'
        SHARE_TOLERANCE), refused here under `traffic` whatever the basis prices them with."""
        if traffic is not None:
            total = math.fsum(item.share for item in traffic)
            if abs(total - 1.0) > SHARE_TOLERANCE:
                raise ValueError(f"the traffic items' shares sum to {total!r}, not 1")
        return traffic

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "vehicle_id": "VIN-5YJ3E1EA7KF000001",
                    "currency": "EUR",
                    "exposure": {"driving_hours_per_year": 400},
                    "traffic": [
                        {"share": 0.7, "density_veh_per_km": 18},
                        {"share": 0.3, "flow_veh_per_h": 1800, "speed_km_per_h": 40},
                    ],
                    "severity": {"mean": 4500, "cv": 1.2},
                    "pricing": {
                        "principle": "standard_deviation",
                        "loading": 0.1,
                        "expense_ratio": 0.25,
                    },
                }
            ]
        },
    )


class TrafficResult(BaseModel):
    """What the chain says for one traffic item."""

    share: float = Field(description="Fraction of trips.")
    density_veh_per_km: float | None = Field(
        description="Density used, veh/km; null when p0 does not depend on density."
    )
    p0: float = Field(description="Free-driving probability at that density.")
    h0: float = Field(description="P(accident) per trip in this traffic.")
    expected_trip_s: float | None = Field(description="Expected trip length, seconds.")


class Quantiles(BaseModel):
    """The 5%, 50% and 95% points of a distribution."""

    q05: float = Field(description="5% quantile.")
    q50: float = Field(description="Median.")
    q95: float = Field(description="95% quantile.")


class MoneyQuantiles(BaseModel):
    """The 5%, 50% and 95% points of an amount of money, as decimal strings."""

    q05: str = Field(description="5% quantile, decimal string in the currency.")
    q50: str = Field(description="Median, decimal string.")
    q95: str = Field(description="95% quantile, decimal string.")


class QuoteBand(BaseModel):
    """Where the parameters' posterior puts the quote's frequency: quantiles of
    seeded draws of the parameters, reproducible from the quote's versions."""

    expected_claims_per_year: Quantiles = Field(description="Of lambda, claims per year.")
    pure_premium: MoneyQuantiles = Field(description="Of lambda x mean severity.")
    draws: int = Field(description="Parameter draws behind the quantiles.")
    rejected_draws: int = Field(
        description="Draws refused because an override made alpha + beta > 1."
    )


class QuoteCredibility(BaseModel):
    """How much of the quote is the vehicle's own data (Buhlmann credibility factors)."""

    z_gamma: float = Field(description="Credibility factor of gamma = alpha + beta.")
    z_theta: float = Field(description="Credibility factor of theta = alpha / gamma.")
    z_p3: float = Field(description="Credibility factor of p3.")
    z_p0: float = Field(description="Credibility factor of p0 (without a density model).")
    h0_mle: float | None = Field(description="h0 at the vehicle's MLE (null: not identified).")
    h0_prior: float = Field(description="E[h0] under the prior alone.")
    h0_posterior_mean: float = Field(description="E[h0] under the vehicle's posterior.")
    h0_numerical_error: float = Field(
        description="Relative numerical error of E[h0]: below 0.01 but where the posterior is "
        "too extreme for its bounded rule (docs/model.md, section 10)."
    )


class Elasticities(BaseModel):
    """d log(accidents per trip) / d log(parameter) at the point estimate."""

    alpha: float | None = Field(description="Of the error probability alpha.")
    beta: float | None = Field(description="Of the delay probability beta.")
    p0: float | None = Field(description="Of the free-driving probability p0.")
    p3: float | None = Field(description="Of the trip-end probability p3.")


class QuoteExplanation(BaseModel):
    """Why the quote is what it is."""

    traffic_shares_of_claims: list[float] = Field(
        description="Per traffic item, its share of the expected claims (they sum to 1)."
    )
    elasticities: Elasticities = Field(
        description="Exact through the chain's linear system; null where h0 = 0."
    )
    gross_premium_alpha_at_prior_median: str | None = Field(
        description="The gross premium with alpha at the prior's median (beta kept): the "
        "vehicle's errors made typical of the fleet. Null without an active prior."
    )
    gross_premium_alpha_halved: str | None = Field(
        description="The gross premium with alpha halved (beta kept): what an autopilot kit "
        "that halves errors is worth. Null where the quote does not determine alpha."
    )


class RowParameters(BaseModel):
    """The per_state family's conflict rows a quote was priced with."""

    alpha: list[float] = Field(description="alpha_i of rows 1..D.")
    beta: list[float] = Field(description="beta_i of rows 1..D (row c: only alpha + beta counts).")
    shrunk: bool = Field(
        description="Whether the rows were shrunk toward the shared estimate with the active "
        "prior's strengths, or are each row's own MLE (the shared estimate where a row has no "
        "data)."
    )


class QuotePreview(BaseModel):
    """A priced quote: inputs, results and the versions it was computed with."""

    vehicle_id: str = Field(description="The vehicle priced.")
    profile_version: int | None = Field(
        description="Version of the profile priced; null for a new vehicle priced at the prior."
    )
    model_version: str = Field(description="Version of the model's mathematics.")
    created_at: datetime = Field(description="When the quote was issued (UTC).")
    currency: str = Field(description="ISO 4217 code of the money fields.")
    exposure: Exposure
    traffic: list[TrafficItem] | None = Field(description="The traffic profile, as given.")
    severity: Severity
    pricing: Pricing
    overrides: Overrides | None = Field(description="The what-if parameters, as given.")
    trips_per_year: float = Field(description="Trips per year (from the exposure).")
    accidents_per_trip: float = Field(description="sum of share x h0 over the traffic.")
    expected_claims_per_year: float = Field(description="lambda = kappa x trips x accidents.")
    aggregate_loss_mean: float = Field(description="E[S] per year, currency units.")
    aggregate_loss_sd: float = Field(description="sd(S) per year, currency units.")
    traffic_results: list[TrafficResult] = Field(description="The chain per traffic item.")
    pure_premium: str = Field(description="E[S], decimal string in the currency.")
    risk_loading: str = Field(description="Risk premium minus E[S], decimal string.")
    expense_loading: str = Field(description="Gross minus risk premium, decimal string.")
    gross_premium: str = Field(description="Risk premium / (1 - expense ratio), decimal.")
    # Quotes issued before these fields existed are read back with their defaults: the MLE,
    # no prior, no calibration, no band and no explanation.
    basis: Literal["posterior_mean", "mle"] = Field("mle", description="The frequency basis.")
    prior_id: str | None = Field(None, description="The prior used (null: none, the MLE).")
    calibration_id: str | None = Field(None, description="The calibration used (null: none).")
    calibration_stale: bool = Field(
        False,
        description="The calibration was fitted under another prior than the active one, or "
        "another model family than the quote's.",
    )
    model_family: ModelFamily = Field(
        "paper",
        description="The model family the quote was priced with (the tenant's when issued).",
    )
    credibility: QuoteCredibility | None = Field(
        None, description="On the posterior_mean basis, in either model family; null on mle."
    )
    band: QuoteBand | None = Field(
        None, description="On the posterior_mean basis, in either model family; null on mle."
    )
    row_parameters: RowParameters | None = Field(
        None, description="The per_state family's rows (null for the paper family)."
    )
    explanation: QuoteExplanation | None = Field(
        None, description="Why the quote is what it is (null only for quotes issued before 1.1)."
    )


class QuoteOut(QuotePreview):
    """An issued quote, stored as issued."""

    quote_id: str = Field(description="The quote's id.")
