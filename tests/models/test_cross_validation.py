"""Cross-validation by vehicle (docs/model.md, section 11) against a loop over the folds
written out here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from models import (
    InvalidParameterError,
    calibrate,
    cross_validate,
    cross_validation_folds,
    fit_elastic,
)
from tests.models.claim_fleets import (
    deviance_by_hand,
    newton_elastic,
    simulated_fleet,
)
from tests.models.test_claim_rows import CLAIMS, H0, TRIPS, VEHICLE

# --- cross-validation -------------------------------------------------------------------------


def test_folds_keep_each_vehicle_whole_and_are_seeded() -> None:
    rng = np.random.default_rng(31)
    vehicle = rng.integers(0, 103, size=1000)  # 103 vehicles, rows interleaved
    folds = cross_validation_folds(vehicle, seed=7)
    for v in np.unique(vehicle):
        assert np.unique(folds[vehicle == v]).size == 1
    per_fold = [np.unique(vehicle[folds == k]).size for k in range(5)]
    assert sorted(per_fold) == [20, 20, 21, 21, 21]
    assert np.array_equal(folds, cross_validation_folds(vehicle, seed=7))
    assert not np.array_equal(folds, cross_validation_folds(vehicle, seed=8))
    # The rows' order does not matter: a vehicle's fold depends on its id and the seed.
    order = rng.permutation(vehicle.size)
    assert np.array_equal(cross_validation_folds(vehicle[order], seed=7), folds[order])
    # Ids need not be numbers.
    names = np.array([f"car-{v:04d}" for v in vehicle])
    assert np.array_equal(cross_validation_folds(names, seed=7), folds)


def test_fewer_vehicles_than_folds_are_refused() -> None:
    with pytest.raises(InvalidParameterError, match="at least as many vehicles") as caught:
        cross_validation_folds([1, 1, 2, 3, 4])
    assert caught.value.field == "folds"
    assert np.unique(cross_validation_folds([1, 1, 2, 3, 4], folds=4)).size == 4
    with pytest.raises(InvalidParameterError, match="at least as many vehicles") as caught:
        calibrate(VEHICLE[:4], TRIPS[:4], CLAIMS[:4], H0[:4])  # 3 vehicles, 5 folds
    assert caught.value.field == "folds"
    assert (
        calibrate(VEHICLE[:4], TRIPS[:4], CLAIMS[:4], H0[:4], folds=3).cross_validation.folds == 3
    )
    with pytest.raises(InvalidParameterError, match="folds"):
        cross_validation_folds([1, 2, 3], folds=1)
    with pytest.raises(InvalidParameterError, match="seed"):
        cross_validation_folds([1, 2, 3], folds=2, seed=-1)


def test_the_cross_validated_deviance_is_a_loop_over_the_folds() -> None:
    """Each fold held out in turn, the three models refitted here on the others (closed forms
    and `newton_elastic`), the held-out deviance summed by hand."""
    rng = np.random.default_rng(32)
    vehicle, trips, claims, h0 = simulated_fleet(rng, 120, b=0.8, rows_per_vehicle=2)
    result = cross_validate(vehicle, trips, claims, h0, seed=3)
    folds = cross_validation_folds(vehicle, seed=3)
    totals = {"proportional": 0.0, "elastic": 0.0, "baseline": 0.0}
    expected = {"proportional": 0.0, "elastic": 0.0, "baseline": 0.0}
    for k in range(5):
        test, train = folds == k, folds != k
        kappa = claims[train].sum() / np.sum(trips[train] * h0[train])
        rate = claims[train].sum() / trips[train].sum()
        kappa_e, b, _ = newton_elastic(trips[train], claims[train], h0[train])
        predicted = {
            "proportional": kappa * trips[test] * h0[test],
            "baseline": rate * trips[test],
            "elastic": kappa_e * trips[test] * h0[test] ** b,
        }
        for name, prediction in predicted.items():
            totals[name] += deviance_by_hand(claims[test], prediction)
            expected[name] += float(prediction.sum())
    assert (result.folds, result.seed) == (5, 3)
    # Out of fold, actual over expected: each fold's claims over the other folds' predictions.
    actual = float(claims.sum())
    assert result.proportional_balance == pytest.approx(
        actual / expected["proportional"], rel=1e-10
    )
    assert result.baseline_balance == pytest.approx(actual / expected["baseline"], rel=1e-10)
    assert result.elastic_balance == pytest.approx(actual / expected["elastic"], rel=1e-8)
    # Sums in another order (closed forms), and the elastic fits' 1e-8: 1e-10 and 1e-8.
    assert result.proportional == pytest.approx(totals["proportional"], rel=1e-10)
    assert result.baseline == pytest.approx(totals["baseline"], rel=1e-10)
    assert result.elastic == pytest.approx(totals["elastic"], rel=1e-8)


def test_a_fold_without_an_elastic_mle_gives_nan() -> None:
    """Claims in vehicle 0 (the largest h0) and vehicle 2 only: all data have an MLE, but the
    fold that holds vehicle 2 out leaves every training claim at the largest h0."""
    vehicle = np.arange(5)
    trips = np.full(5, 1000.0)
    h0 = np.array([5e-3, 1e-3, 2e-3, 3e-3, 4e-3])
    claims = np.array([6, 0, 2, 0, 0])
    fit_elastic(trips, claims, h0)  # exists
    result = cross_validate(vehicle, trips, claims, h0)
    assert math.isnan(result.elastic)
    assert math.isnan(result.elastic_balance)
    assert math.isfinite(result.proportional)
    assert math.isfinite(result.proportional_balance)


def test_a_fleet_without_claims_has_no_balance_out_of_fold() -> None:
    result = cross_validate(range(10), [10.0] * 10, [0] * 10, [0.01 * (i + 1) for i in range(10)])
    assert math.isnan(result.proportional_balance)
    assert math.isnan(result.baseline_balance)
    assert result.proportional == 0.0
