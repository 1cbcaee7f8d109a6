"""Cross-validation of the three claim models by vehicle (docs/model.md, section 11): each
model's held-out Poisson deviance and actual over expected over K folds.

Vehicles (never rows) are dealt into K folds (default 5) by a seeded PCG64 permutation of the
sorted vehicle ids, position mod K, so the folds differ in size by at most one vehicle and do
not depend on the order of the rows. Each model is fitted on K - 1 folds and its Poisson
deviance summed over the held-out rows of the K-th; the figure reported is the sum over the K
folds (on the scale of the in-sample deviance of all rows). Fewer vehicles than folds is
refused: the caller asks for fewer folds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from models.claim_models import deviance_sum, elastic_glm, elastic_obstacle
from models.claim_rows import claim_columns, sum_by, vehicle_index
from models.errors import InvalidParameterError

#: Folds of the cross-validation (docs/model.md, section 11).
DEFAULT_FOLDS = 5
#: The seed of the fold assignment when the caller gives none; a calibration records its seed.
DEFAULT_FOLD_SEED = 0


@dataclass(frozen=True, slots=True)
class CrossValidation:
    """Out-of-sample Poisson deviance of each model, folds by vehicle (docs/model.md,
    section 11)."""

    folds: int
    """K: each model is fitted K times, each time without one fold."""
    seed: int
    """The seed of the fold assignment (PCG64)."""
    proportional: float
    """Sum over the folds of the held-out rows' deviance under the other folds' fit."""
    elastic: float
    """The same for the elastic model; NaN when some fold's training rows have no elastic MLE
    (see `models.claim_models.fit_elastic`), which only a small fleet meets."""
    baseline: float
    """The same for the exposure-only model."""
    proportional_balance: float
    """Out of fold, actual over expected: the claims of all rows over their predictions by
    the fits without their folds. In sample a Poisson fit with an intercept makes it 1 by
    construction; out of fold it says whether the model prices vehicles it was not fitted to
    at what they claim."""
    elastic_balance: float
    """The same for the elastic model (NaN where its deviance is)."""
    baseline_balance: float
    """The same for the exposure-only model."""


def cross_validation_folds(
    vehicle: ArrayLike, *, folds: int = DEFAULT_FOLDS, seed: int = DEFAULT_FOLD_SEED
) -> NDArray[np.int64]:
    """Each row's fold, 0..folds-1: all rows of a vehicle in one fold. The sorted distinct
    vehicle ids are permuted by PCG64(seed) and dealt out in turn, so fold sizes differ by at
    most one vehicle and the assignment depends on the ids and the seed only, not on the order
    of the rows. At least 2 folds, and at least as many vehicles as folds."""
    ids, inverse = vehicle_index(vehicle, None)
    fold_of_vehicle: NDArray[np.int64] = vehicle_folds(ids.size, folds, seed)
    return fold_of_vehicle[inverse]


def vehicle_folds(n_vehicles: int, folds: int, seed: int) -> NDArray[np.int64]:
    """Each of `n_vehicles` sorted vehicles' fold (`cross_validation_folds`), with `folds` and
    `seed` checked."""
    if isinstance(folds, bool) or not isinstance(folds, int | np.integer) or folds < 2:
        raise InvalidParameterError("folds", folds, "must be a whole number >= 2")
    if n_vehicles < folds:
        raise InvalidParameterError(
            "folds",
            folds,
            f"folds by vehicle need at least as many vehicles; there are {n_vehicles}: "
            "ask for fewer folds",
        )
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InvalidParameterError("seed", seed, "must be a whole number >= 0")
    order = np.random.Generator(np.random.PCG64(int(seed))).permutation(n_vehicles)
    fold = np.empty(n_vehicles, dtype=np.int64)
    fold[order] = np.arange(n_vehicles, dtype=np.int64) % folds
    return fold


def cross_validate(
    vehicle: ArrayLike,
    exposure_trips: ArrayLike,
    claim_count: ArrayLike,
    h0: ArrayLike,
    *,
    folds: int = DEFAULT_FOLDS,
    seed: int = DEFAULT_FOLD_SEED,
) -> CrossValidation:
    """K-fold cross-validated Poisson deviance of the three models, folds by vehicle
    (`cross_validation_folds`)."""
    exposure, counts, h = claim_columns(exposure_trips, claim_count, h0)
    ids, inverse = vehicle_index(vehicle, exposure.size)
    fold = vehicle_folds(ids.size, folds, seed)[inverse]
    return held_out_deviance(fold, folds, seed, exposure, counts, h)


def held_out_deviance(
    fold: NDArray[np.int64],
    folds: int,
    seed: int,
    exposure: NDArray[np.float64],
    counts: NDArray[np.int64],
    h: NDArray[np.float64],
) -> CrossValidation:
    """`cross_validate` of checked columns and each row's fold.

    Each row is predicted by the fit without its fold, so one deviance over all rows is the
    sum of the folds' held-out deviances. The closed forms take one pass of per-fold sums."""
    mu = exposure * h

    def without_own_fold(values: NDArray[np.float64]) -> NDArray[np.float64]:
        return (float(np.sum(values)) - sum_by(fold, values, folds))[fold]

    claims = counts.astype(np.float64)
    total = float(np.sum(claims))
    trained_claims = without_own_fold(claims)
    proportional_expected = trained_claims / without_own_fold(mu) * mu
    baseline_expected = trained_claims / without_own_fold(exposure) * exposure
    x = np.log(h)
    expected = np.empty_like(exposure)
    elastic = elastic_balance = math.nan
    for k in range(folds):
        held_out = fold == k
        train = ~held_out
        if elastic_obstacle(x[train], counts[train]) is not None:
            break
        log_kappa, b, _ = elastic_glm(exposure[train], counts[train], x[train])
        expected[held_out] = exposure[held_out] * np.exp(log_kappa + b * x[held_out])
    else:
        elastic = deviance_sum(counts, expected)
        elastic_balance = _ratio(total, float(np.sum(expected)))
    return CrossValidation(
        folds=folds,
        seed=int(seed),
        proportional=deviance_sum(counts, proportional_expected),
        elastic=elastic,
        baseline=deviance_sum(counts, baseline_expected),
        proportional_balance=_ratio(total, float(np.sum(proportional_expected))),
        elastic_balance=elastic_balance,
        baseline_balance=_ratio(total, float(np.sum(baseline_expected))),
    )


def _ratio(actual: float, expected: float) -> float:
    """Actual over expected; NaN where nothing was expected (no training claims at all)."""
    return actual / expected if expected > 0.0 else math.nan
