"""How well the chain describes a vehicle (docs/model.md, section 13): the goodness of fit of the
paper's chain, the comparison of the model families, and behaviour drift."""

from __future__ import annotations

from typing import Literal, Self

from pydantic import BaseModel, ConfigDict, Field, JsonValue

from app.schemas.common import ModelFamily
from models import Dispersion

CELLS = "(down, stay, up): toward state 0, staying, toward the crash"


class RowFitOut(BaseModel):
    """One conflict row's moves, observed and as the fitted paper chain expects them. Jumps of
    more than one state are counted in their direction's adjacent cell."""

    row: int = Field(description="The state 1..D.")
    kind: Literal["tension", "conflict", "relaxation"] = Field(
        description="Below the conflict state, the conflict state, or above it."
    )
    observed: list[int] = Field(description=f"Moves out of the row, {CELLS}.")
    expected: list[float] = Field(description=f"Expected moves under the fit, {CELLS}.")
    residuals: list[float | None] = Field(
        description=f"Standardised residuals, {CELLS}; null where nothing is expected."
    )


class GoodnessOfFitOut(BaseModel):
    """The G-test of the paper's chain against the saturated chain on rows 1..D."""

    g_statistic: float | None = Field(description="G = 2 sum O ln(O / E); null without data.")
    df: int = Field(
        description="Free cells of the saturated rows with data minus the paper parameters "
        "those data identify."
    )
    p_value: float | None = Field(description="P(G at least this large | the paper's chain).")
    p_value_method: Literal["chi_square", "bootstrap"] | None = Field(
        description="chi_square, or bootstrap (seeded, refitted) when more than 20% of the "
        "expected cells are below 5; null when there is nothing to test."
    )
    bootstrap_replicates: int = Field(description="Replicates drawn (0 on chi_square).")
    pearson_x2: float | None = Field(description="Pearson's X^2 over the same cells.")
    small_expected_share: float | None = Field(description="Share of the expected cells below 5.")
    worst_rows: list[RowFitOut] = Field(
        description="The rows that contribute most to G, worst first (at most three)."
    )


class FamilyFitOut(BaseModel):
    """One family's fit to the vehicle's counts, at its maximum-likelihood estimate."""

    log_likelihood: float | None = Field(description="log L over rows 1..D; null without data.")
    n_parameters: int = Field(description="Parameters the data identify.")
    bic: float | None = Field(description="-2 log L + n_parameters ln(transitions in rows 1..D).")


class FamiliesOut(BaseModel):
    """Which family the data support: the likelihood-ratio test of `paper` within
    `per_state`, and BIC."""

    paper: FamilyFitOut
    per_state: FamilyFitOut
    lr_statistic: float | None = Field(description="2 (log L per_state - log L paper).")
    lr_df: int = Field(description="Identified per_state parameters minus the paper's.")
    lr_p_value: float | None = Field(description="chi-square(lr_df) p-value of lr_statistic.")
    preferred: ModelFamily | None = Field(
        description="The family with the lower BIC (paper on a tie); null without data."
    )


class DriftOut(BaseModel):
    """The homogeneity test of the vehicle's older and newer transitions (trips in the order
    they were recorded, cut where half of the rows 1..D transitions are behind)."""

    g_statistic: float = Field(description="G of the two halves against their pooled rows.")
    df: int = Field(description="Degrees of freedom.")
    p_value: float | None = Field(description="chi-square(df) p-value; null when df = 0.")
    older_trips: int = Field(description="Trips in the older half.")
    newer_trips: int = Field(description="Trips in the newer half.")
    count_uploads_left_out: int = Field(
        description="Aggregated count uploads of the vehicle (state-counts), which have no trip "
        "order and are not in either half; the profile's own test includes them."
    )


class DispersionOut(BaseModel):
    """A part's between-trip dispersion: whether its probability varies from trip to trip
    beyond the chain's binomial counts (docs/model.md, section 10, "Between-trip
    dispersion")."""

    statistic: float = Field(
        description="Q = sum over trips of (k_t - n_t p)^2 on the chi-square scale of df "
        "(Satterthwaite); Pearson's X^2 over trips for trips of equal size."
    )
    df: float = Field(description="Satterthwaite's degrees of freedom (m - 1 for m equal trips).")
    p_value: float = Field(description="P(chi-square(df) >= statistic) without dispersion.")
    ratio: float = Field(description="Q over its mean without dispersion: about 1 without it.")
    rho: float = Field(
        description="The correlation of two trials of one trip, by the method of moments "
        "(clipped to [0, 1]): a trip of n trials is worth n / (1 + (n - 1) rho) of them."
    )

    @classmethod
    def of(cls, found: Dispersion, **more: int) -> Self:
        """The output of the model's figures (`more`: a subclass's fields of its own)."""
        return cls(
            statistic=found.statistic,
            df=found.degrees_of_freedom,
            p_value=found.p_value,
            ratio=found.ratio,
            rho=found.rho,
            **more,
        )


class BetweenTripsOut(BaseModel):
    """Per part, the between-trip dispersion of the vehicle's recorded trips (null where its
    trips say nothing of it: every trial alike, or all in one trip). p3 has none: each trip
    ends once."""

    trips: int = Field(description="The trips recorded (state-count uploads are not trips).")
    gamma: DispersionOut | None = Field(description="gamma = alpha + beta's.")
    theta: DispersionOut | None = Field(description="theta = alpha / gamma's.")
    p0: DispersionOut | None = Field(description="p0's (free driving kept).")


_ROW_EXAMPLE: dict[str, JsonValue] = {
    "row": 3,
    "kind": "relaxation",
    "observed": [41, 12, 9],
    "expected": [44.1, 14.9, 3.0],
    "residuals": [-0.47, -0.75, 3.46],
}


class FitReport(BaseModel):
    """A vehicle's full goodness of fit: every row, the families, drift and the between-trip
    dispersion."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "vehicle_id": "VIN-0001",
                    "profile_version": 42,
                    "fit": {
                        "g_statistic": 19.8,
                        "df": 14,
                        "p_value": 0.137,
                        "p_value_method": "chi_square",
                        "bootstrap_replicates": 0,
                        "pearson_x2": 21.3,
                        "small_expected_share": 0.125,
                        "worst_rows": [_ROW_EXAMPLE],
                    },
                    "rows": [_ROW_EXAMPLE],
                    "families": {
                        "paper": {"log_likelihood": -1702.4, "n_parameters": 2, "bic": 3420.1},
                        "per_state": {
                            "log_likelihood": -1693.9,
                            "n_parameters": 15,
                            "bic": 3496.0,
                        },
                        "lr_statistic": 17.0,
                        "lr_df": 13,
                        "lr_p_value": 0.199,
                        "preferred": "paper",
                    },
                    "drift": {
                        "g_statistic": 12.4,
                        "df": 16,
                        "p_value": 0.716,
                        "older_trips": 21,
                        "newer_trips": 21,
                        "count_uploads_left_out": 0,
                    },
                    "drift_unavailable": None,
                    "between_trips": {
                        "trips": 42,
                        "gamma": {
                            "statistic": 48.2,
                            "df": 40.6,
                            "p_value": 0.19,
                            "ratio": 1.19,
                            "rho": 0.0004,
                        },
                        "theta": {
                            "statistic": 37.9,
                            "df": 40.1,
                            "p_value": 0.57,
                            "ratio": 0.95,
                            "rho": 0.0,
                        },
                        "p0": None,
                    },
                }
            ]
        }
    )

    vehicle_id: str = Field(description="The client's id of the vehicle.")
    profile_version: int = Field(description="The profile whose counts were tested.")
    fit: GoodnessOfFitOut
    rows: list[RowFitOut] = Field(description="Every row 1..D.")
    families: FamiliesOut
    drift: DriftOut | None = Field(
        description="Null when it cannot be computed; `drift_unavailable` says why."
    )
    drift_unavailable: str | None = Field(
        description="Why there is no drift test (e.g. the vehicle was fed by state counts "
        "only, or fewer than two trips); null when there is one."
    )
    between_trips: BetweenTripsOut | None = Field(
        None,
        description="The between-trip dispersion of the vehicle's trips; null with fewer than "
        "two recorded trips.",
    )
