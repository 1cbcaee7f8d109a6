"""Validation of a model's claim predictions (docs/model.md, section 11): actual against
expected claims by groups of vehicles, and the ordered-Lorenz Gini index.

Rows are summed per vehicle (exposure, actual claims, expected claims under a model's
predictions); vehicles are sorted by predicted claims per trip and cut, by whole vehicles, at
the cumulative exposure nearest to g/G of the total (g = 1..G-1), G = 10, or 5 below 50
vehicles (or one group per vehicle below 5). When no vehicle has more than 1/G of the exposure,
each group is then within the largest vehicle's exposure of 1/G of the total. A vehicle with
more than that makes several cuts want the same boundary; they are spread over the neighbouring
boundaries, one vehicle apart, so that no group is empty (the groups around such a vehicle are
then small: whole vehicles allow no better). The Gini index is that of the ordered Lorenz curve
of Frees, Meyers and Cummings (2011) with the exposure-only premium as the base: vehicles in
ascending order of predicted rate, x the cumulative share of exposure (the base premium's
share), y the cumulative share of actual claims, and

    Gini = 1 - 2 * (area under the curve, by the trapezoid rule),

twice the area between the diagonal and the curve. It is positive when the model's ordering
puts the claims in the vehicles it rates riskier, 0 for an ordering that carries no
information, negative for a reversed one. Vehicles with equal predicted rates form one step of
the curve (the average over their orderings).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from models.claim_rows import claim_columns, float_column, sum_by, vehicle_index
from models.errors import InvalidParameterError

#: Validation groups, and the groups below `FEW_VEHICLES` vehicles (docs/model.md, section 11).
VALIDATION_GROUPS = 10
FEW_VEHICLES_GROUPS = 5
FEW_VEHICLES = 50


@dataclass(frozen=True, slots=True)
class ValidationGroup:
    """Vehicles of adjacent predicted claims per trip, about 1/G of the exposure."""

    n_vehicles: int
    """Vehicles in the group (whole vehicles: a vehicle is never split)."""
    exposure: float
    """Trips of the group's vehicles."""
    actual: int
    """Claims observed."""
    expected: float
    """Claims the model predicts."""
    actual_over_expected: float
    """actual / expected; NaN when expected is 0."""


@dataclass(frozen=True, slots=True)
class Validation:
    """How well a model's predictions order and size the claims (docs/model.md, section 11)."""

    groups: tuple[ValidationGroup, ...]
    """From the lowest predicted claims per trip to the highest."""
    gini: float
    """Gini index of the ordered Lorenz curve (module docstring): > 0 when the ordering is
    right, about 0 when it carries no information; NaN without claims (no curve)."""


def claims_validation(
    vehicle: ArrayLike,
    exposure_trips: ArrayLike,
    claim_count: ArrayLike,
    expected_claims: ArrayLike,
    *,
    n_groups: int | None = None,
) -> Validation:
    """Actual against expected claims by groups of vehicles of about equal exposure, ordered by
    the predicted claims per trip of `expected_claims` (any model's prediction for each row),
    and the ordered-Lorenz Gini index. Rows are summed per vehicle first. `n_groups` defaults
    to 10, or 5 below 50 vehicles, and never exceeds the number of vehicles."""
    exposure = float_column("exposure_trips", exposure_trips)
    exposure, counts, _ = claim_columns(exposure, claim_count, np.ones_like(exposure))
    expected = float_column("expected_claims", expected_claims, exposure.size)
    bad = np.flatnonzero(expected < 0.0)
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"expected_claims[{i}]", float(expected[i]), "must be >= 0")
    ids, inverse = vehicle_index(vehicle, exposure.size)
    return grouped_validation(inverse, ids.size, exposure, counts, expected, n_groups)


def grouped_validation(
    inverse: NDArray[np.int64],
    n_vehicles: int,
    exposure: NDArray[np.float64],
    counts: NDArray[np.int64],
    expected: NDArray[np.float64],
    n_groups: int | None,
) -> Validation:
    """`claims_validation` of checked columns, each row's vehicle given as its position among
    the `n_vehicles` sorted vehicles (`models.claim_rows.vehicle_index`)."""
    if n_groups is None:
        n_groups = min(
            VALIDATION_GROUPS if n_vehicles >= FEW_VEHICLES else FEW_VEHICLES_GROUPS, n_vehicles
        )
    elif isinstance(n_groups, bool) or not 1 <= n_groups <= n_vehicles:
        raise InvalidParameterError(
            "n_groups", n_groups, f"must lie in 1..{n_vehicles} (groups are of whole vehicles)"
        )
    vehicle_exposure = sum_by(inverse, exposure, n_vehicles)
    vehicle_actual = sum_by(inverse, counts.astype(np.float64), n_vehicles)
    vehicle_expected = sum_by(inverse, expected, n_vehicles)
    rate = vehicle_expected / vehicle_exposure
    order = np.argsort(rate, kind="stable")
    cuts = _equal_exposure_cuts(vehicle_exposure[order], n_groups)
    starts = cuts[:-1]
    group_exposure = np.add.reduceat(vehicle_exposure[order], starts)
    group_actual = np.add.reduceat(vehicle_actual[order], starts)
    group_expected = np.add.reduceat(vehicle_expected[order], starts)
    groups = tuple(
        ValidationGroup(
            n_vehicles=int(cuts[g + 1] - cuts[g]),
            exposure=float(group_exposure[g]),
            actual=round(float(group_actual[g])),
            expected=float(group_expected[g]),
            actual_over_expected=(
                float(group_actual[g] / group_expected[g]) if group_expected[g] > 0 else math.nan
            ),
        )
        for g in range(n_groups)
    )
    gini = _gini(vehicle_exposure, vehicle_actual, rate) if group_actual.sum() > 0 else math.nan
    return Validation(groups=groups, gini=gini)


def _equal_exposure_cuts(ordered_exposure: NDArray[np.float64], n_groups: int) -> NDArray[np.int64]:
    """Cut points 0 = c_0 < c_1 < ... < c_G = n: group g holds vehicles c_g..c_{g+1}-1. c_g
    is the vehicle boundary whose cumulative exposure is nearest g/G of the total (the lower
    one on a tie). Cuts that fall on one boundary (a vehicle with more than 1/G of the
    exposure) are pushed apart, one vehicle at a time, so that every group has a vehicle."""
    n = ordered_exposure.size
    cumulative = np.concatenate(([0.0], np.cumsum(ordered_exposure)))
    targets = cumulative[-1] * np.arange(1, n_groups) / n_groups
    above = np.clip(np.searchsorted(cumulative, targets), 1, n)
    nearer_below = targets - cumulative[above - 1] <= cumulative[above] - targets
    cuts = np.empty(n_groups + 1, dtype=np.int64)
    cuts[0], cuts[-1] = 0, n
    cuts[1:-1] = np.where(nearer_below, above - 1, above)
    for g in range(1, n_groups):
        cuts[g] = max(cuts[g], cuts[g - 1] + 1)
    for g in range(n_groups - 1, 0, -1):
        cuts[g] = min(cuts[g], cuts[g + 1] - 1)
    return cuts


def ordered_lorenz_gini(exposure: ArrayLike, actual: ArrayLike, predicted_rate: ArrayLike) -> float:
    """Gini = 1 - 2 x the area under the ordered Lorenz curve (Frees, Meyers and Cummings
    2011, with exposure as the base premium): units in ascending order of `predicted_rate`,
    cumulative share of `exposure` against cumulative share of `actual` (claims, or losses),
    ties as one step. In [-1, 1]; > 0 when the ordering finds the claims."""
    weights = float_column("exposure", exposure)
    n = weights.size
    losses = float_column("actual", actual, n)
    rate = float_column("predicted_rate", predicted_rate, n)
    bad = np.flatnonzero(weights <= 0.0)
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"exposure[{i}]", float(weights[i]), "must be > 0")
    bad = np.flatnonzero(losses < 0.0)
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"actual[{i}]", float(losses[i]), "must be >= 0")
    if not np.any(losses > 0.0):
        raise InvalidParameterError("actual", 0.0, "no claims: the Lorenz curve is undefined")
    return _gini(weights, losses, rate)


def _gini(
    exposure: NDArray[np.float64], actual: NDArray[np.float64], rate: NDArray[np.float64]
) -> float:
    order = np.argsort(rate, kind="stable")
    ordered_rate = rate[order]
    block_ends = np.append(np.flatnonzero(np.diff(ordered_rate) != 0.0), ordered_rate.size - 1)
    x_cum = np.cumsum(exposure[order])
    y_cum = np.cumsum(actual[order])
    x = np.concatenate(([0.0], x_cum[block_ends] / x_cum[-1]))
    y = np.concatenate(([0.0], y_cum[block_ends] / y_cum[-1]))
    area = 0.5 * float(np.sum(np.diff(x) * (y[1:] + y[:-1])))
    return 1.0 - 2.0 * area
