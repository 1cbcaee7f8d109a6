"""A calibration gathers the claim models, their cross-validation, the validation and the
severity, and prices by its model (docs/model.md, section 11).
"""

from __future__ import annotations

import numpy as np
import pytest

from models import (
    InvalidParameterError,
    calibrate,
    claims_validation,
    cross_validate,
    fit_baseline,
    fit_elastic,
    fit_proportional,
    fit_severity,
)
from tests.models.claim_fleets import (
    simulated_fleet,
)
from tests.models.test_claim_rows import CLAIMS, H0, TRIPS, VEHICLE
from tests.models.test_premium import TRAFFIC


def test_an_unknown_model_is_refused() -> None:
    with pytest.raises(InvalidParameterError) as caught:
        calibrate(VEHICLE, TRIPS, CLAIMS, H0, model="poisson", folds=2)  # type: ignore[arg-type]
    assert caught.value.field == "model"


# --- the calibration and its frequency rule ---------------------------------------------------


def test_a_calibration_gathers_the_fits_under_the_chosen_model() -> None:
    rng = np.random.default_rng(51)
    vehicle, trips, claims, h0 = simulated_fleet(rng, 80, b=0.8, rows_per_vehicle=2)
    amounts = rng.gamma(2.0, 1000.0, int(claims.sum()))
    proportional = calibrate(vehicle, trips, claims, h0, claim_amounts=amounts, seed=5)
    assert proportional.model == "proportional"
    assert proportional.proportional == fit_proportional(trips, claims, h0)
    assert proportional.elastic == fit_elastic(trips, claims, h0)
    assert proportional.baseline == fit_baseline(trips, claims)
    assert proportional.cross_validation == cross_validate(vehicle, trips, claims, h0, seed=5)
    assert proportional.severity == fit_severity(amounts)
    assert (proportional.n_rows, proportional.n_vehicles) == (160, 80)
    assert (proportional.kappa, proportional.b) == (proportional.proportional.kappa, 1.0)
    expected = proportional.kappa * trips * h0
    assert proportional.validation == claims_validation(vehicle, trips, claims, expected)

    elastic = calibrate(vehicle, trips, claims, h0, model="elastic")
    assert elastic.severity is None
    assert (elastic.kappa, elastic.b) == (elastic.elastic.kappa, elastic.elastic.b)
    groups = claims_validation(vehicle, trips, claims, elastic.kappa * trips * h0**elastic.b).groups
    for got, want in zip(elastic.validation.groups, groups, strict=True):
        assert got.expected == pytest.approx(want.expected, rel=1e-12)  # exp(log) vs power
    # b > 0: both models order the vehicles alike, so the Gini is the same.
    assert elastic.validation.gini == pytest.approx(proportional.validation.gini, abs=1e-14)


def test_a_calibration_prices_by_its_own_model() -> None:
    rng = np.random.default_rng(52)
    vehicle, trips, claims, h0 = simulated_fleet(rng, 60, b=0.8)
    calibration = calibrate(vehicle, trips, claims, h0, model="elastic")
    frequency = calibration.claim_frequency(TRAFFIC, trips_per_year=1000.0)
    by_hand = (
        calibration.elastic.kappa * 1000 * (0.25 * 1e-4**calibration.b + 0.75 * 4e-4**calibration.b)
    )
    assert frequency.expected_claims_per_year == pytest.approx(by_hand, rel=1e-14)
