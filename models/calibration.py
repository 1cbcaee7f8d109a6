"""Calibration of the chain's accident probability to claims (docs/model.md, section 11): the
three claim models fitted, cross-validated and validated, with the claims' severity, as one
`Calibration` whose kappa and b price the quotes."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from models.claim_models import (
    BaselineFit,
    ElasticFit,
    ProportionalFit,
    fit_baseline,
    fit_elastic,
    fit_proportional,
)
from models.claim_rows import claim_columns, vehicle_index
from models.claims_validation import Validation, grouped_validation
from models.cross_validation import (
    DEFAULT_FOLD_SEED,
    DEFAULT_FOLDS,
    CrossValidation,
    held_out_deviance,
    vehicle_folds,
)
from models.errors import InvalidParameterError
from models.premium import ClaimFrequency, TrafficExposure, calibrated_claim_frequency
from models.severity import SeverityFit, fit_severity

CalibrationModel = Literal["proportional", "elastic"]
"""Which fit quotes use (docs/model.md, section 11): E[N] = kappa mu, or kappa E h0^b."""


@dataclass(frozen=True, slots=True)
class Calibration:
    """The whole calibration (docs/model.md, section 11) for one set of claim rows: the three
    fits, their cross-validated deviance, the validation of the model quotes use, and the
    severity."""

    model: CalibrationModel
    """The fit quotes use."""
    proportional: ProportionalFit
    """E[N] = kappa mu."""
    elastic: ElasticFit
    """log E[N] = log trips + log kappa + b log h0."""
    baseline: BaselineFit
    """E[N] = r trips."""
    cross_validation: CrossValidation
    """Each model's cross-validated deviance, folds by vehicle."""
    validation: Validation
    """Groups and Gini under `model`'s predictions (the Gini is the same for both models
    when b > 0: both order the vehicles by their exposure-weighted h0)."""
    severity: SeverityFit | None
    """The Gamma fit of the claim amounts; None when no amounts were given."""
    n_rows: int
    """Claim rows fitted."""
    n_vehicles: int
    """Distinct vehicles among them."""

    @property
    def kappa(self) -> float:
        """The chosen model's kappa."""
        return self.proportional.kappa if self.model == "proportional" else self.elastic.kappa

    @property
    def b(self) -> float:
        """The chosen model's elasticity: 1 for the proportional model."""
        return 1.0 if self.model == "proportional" else self.elastic.b

    def claim_frequency(
        self,
        traffic: Sequence[TrafficExposure],
        *,
        trips_per_year: float | None = None,
        driving_hours_per_year: float | None = None,
    ) -> ClaimFrequency:
        """`calibrated_claim_frequency` with this calibration's kappa and b."""
        return calibrated_claim_frequency(
            traffic,
            kappa=self.kappa,
            b=self.b,
            trips_per_year=trips_per_year,
            driving_hours_per_year=driving_hours_per_year,
        )


def calibrate(
    vehicle: ArrayLike,
    exposure_trips: ArrayLike,
    claim_count: ArrayLike,
    h0: ArrayLike,
    *,
    model: CalibrationModel = "proportional",
    claim_amounts: ArrayLike | None = None,
    folds: int = DEFAULT_FOLDS,
    seed: int = DEFAULT_FOLD_SEED,
) -> Calibration:
    """Calibrate to claim rows (one per vehicle and period; docs/model.md, section 11): the
    proportional, elastic and baseline fits, their `folds`-fold cross-validated deviance (folds by
    vehicle, seeded), the validation under `model`'s predictions, and the Gamma severity of
    `claim_amounts` (a flat array of the claims' amounts; it need not match the counts).

    Rows with h0 = 0 or no trips must be left out first (`split_claim_rows`); any left in are
    an InvalidParameterError naming the row, as is every other value out of its domain. Data
    on which the elastic model has no MLE (no claims, one h0, every claim at the smallest or
    largest h0) and fewer vehicles than folds are refused too."""
    if model not in ("proportional", "elastic"):
        raise InvalidParameterError("model", model, "must be proportional or elastic")
    exposure, counts, h = claim_columns(exposure_trips, claim_count, h0)
    ids, inverse = vehicle_index(vehicle, exposure.size)
    fold = vehicle_folds(ids.size, folds, seed)[inverse]
    severity = None if claim_amounts is None else fit_severity(claim_amounts)
    proportional = fit_proportional(exposure, counts, h)
    elastic = fit_elastic(exposure, counts, h)
    baseline = fit_baseline(exposure, counts)
    if model == "proportional":
        expected = proportional.kappa * exposure * h
    else:
        expected = exposure * np.exp(math.log(elastic.kappa) + elastic.b * np.log(h))
    return Calibration(
        model=model,
        proportional=proportional,
        elastic=elastic,
        baseline=baseline,
        cross_validation=held_out_deviance(fold, folds, seed, exposure, counts, h),
        validation=grouped_validation(inverse, ids.size, exposure, counts, expected, None),
        severity=severity,
        n_rows=int(exposure.size),
        n_vehicles=int(ids.size),
    )
