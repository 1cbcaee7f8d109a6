"""Validation groups and the ordered-Lorenz Gini (docs/model.md, section 11).

References: simulated fleets, the lognormal's Lorenz curve, and sums by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from scipy import stats

from models import (
    calibrate,
    claims_validation,
    ordered_lorenz_gini,
)
from tests.models.claim_fleets import (
    simulated_fleet,
)

# --- the Gini on simulated fleets ------------------------------------------------------------


def test_the_gini_finds_risk_and_finds_none_in_shuffled_h0() -> None:
    """2000 vehicles with log h0 of sd 0.8: ordered by h0 the Lorenz curve is the lognormal's,
    Gini 2 Phi(0.8 / sqrt 2) - 1 = 0.428 (exposure is independent of h0); with h0 shuffled
    it is 0 in expectation. Over 200 such fleets the Gini's spread is 0.013 and 0.020: the
    bounds are four of them."""
    rng = np.random.default_rng(14)
    vehicle, trips, claims, h0 = simulated_fleet(rng, 2000)
    informed = calibrate(vehicle, trips, claims, h0).validation.gini
    assert informed == pytest.approx(2 * stats.norm.cdf(0.8 / math.sqrt(2)) - 1, abs=0.05)
    shuffled = rng.permutation(h0)
    blind = claims_validation(vehicle, trips, claims, trips * shuffled).gini
    assert abs(blind) < 0.08


# --- validation groups ------------------------------------------------------------------------


def test_groups_hold_whole_vehicles_and_add_up_to_the_data() -> None:
    rng = np.random.default_rng(21)
    vehicle, trips, claims, h0 = simulated_fleet(rng, 137, rows_per_vehicle=3)
    expected = 0.4 * trips * h0
    validation = claims_validation(vehicle, trips, claims, expected)
    groups = validation.groups
    assert len(groups) == 10
    assert sum(g.n_vehicles for g in groups) == 137
    assert sum(g.actual for g in groups) == claims.sum()
    # Sums of the same numbers in another order: 1e-12 relative.
    assert sum(g.exposure for g in groups) == pytest.approx(trips.sum(), rel=1e-12)
    assert sum(g.expected for g in groups) == pytest.approx(expected.sum(), rel=1e-12)
    # Whole vehicles, in order of predicted claims per trip: rebuilt here per vehicle.
    per_vehicle_trips = np.array([trips[vehicle == v].sum() for v in range(137)])
    per_vehicle_rate = np.array([expected[vehicle == v].sum() for v in range(137)])
    per_vehicle_rate /= per_vehicle_trips
    ordered_trips = per_vehicle_trips[np.argsort(per_vehicle_rate)]
    ends = np.cumsum([g.n_vehicles for g in groups])
    starts = ends - np.array([g.n_vehicles for g in groups])
    for group, start, end in zip(groups, starts, ends, strict=True):
        assert group.exposure == pytest.approx(ordered_trips[start:end].sum(), rel=1e-12)
        assert group.actual_over_expected == pytest.approx(group.actual / group.expected)
    rates = [g.expected / g.exposure for g in groups]
    assert rates == sorted(rates)


def test_five_groups_below_fifty_vehicles() -> None:
    rng = np.random.default_rng(22)
    for vehicles, n_groups in ((49, 5), (50, 10), (7, 5), (3, 3)):
        vehicle, trips, claims, h0 = simulated_fleet(rng, vehicles, rows_per_vehicle=2)
        validation = claims_validation(vehicle, trips, claims, trips * h0)
        assert len(validation.groups) == n_groups
        assert all(g.n_vehicles >= 1 for g in validation.groups)


def test_a_vehicle_bigger_than_a_group_leaves_no_group_empty() -> None:
    """The last vehicle has 98% of the exposure: every cut's nearest boundary is the one before
    it, and the cuts are moved apart by a vehicle each, as documented. Whole vehicles allow no
    equal groups here; the rule still gives five groups, none empty."""
    trips = np.array([1.0] * 20 + [1000.0])
    vehicle = np.arange(21)
    claims = np.ones(21, dtype=np.int64)
    validation = claims_validation(vehicle, trips, claims, trips * np.linspace(1e-4, 1e-3, 21))
    assert [g.n_vehicles for g in validation.groups] == [17, 1, 1, 1, 1]
    assert validation.groups[-1].exposure == 1000.0


def test_a_group_without_expected_claims_has_no_ratio() -> None:
    vehicle = np.arange(10)
    trips = np.full(10, 100.0)
    expected = np.array([0.0, 0.0, 1, 1, 2, 2, 3, 3, 4, 4], dtype=np.float64)
    validation = claims_validation(vehicle, trips, np.ones(10, dtype=np.int64), expected)
    assert math.isnan(validation.groups[0].actual_over_expected)
    assert validation.groups[1].actual_over_expected == 1.0
    # Without claims there is no Lorenz curve, but the groups still say A/E = 0.
    nothing = claims_validation(vehicle, trips, np.zeros(10, dtype=np.int64), expected)
    assert math.isnan(nothing.gini)
    assert [g.actual_over_expected for g in nothing.groups[1:]] == [0.0] * 4


@given(
    st.lists(st.floats(1.0, 100.0), min_size=50, max_size=300),
    st.integers(0, 2**32 - 1),
)
def test_cuts_sit_at_the_nearest_vehicle_boundary(trips_list: list[float], seed: int) -> None:
    """When no vehicle has more than a group's share, every group's exposure is within the
    largest vehicle's exposure of 1/G of the total (each cut is within half of it of its
    target)."""
    trips = np.array(trips_list)
    n = trips.size
    rate = np.random.default_rng(seed).permutation(n) + 1.0
    claims = np.ones(n, dtype=np.int64)
    validation = claims_validation(np.arange(n), trips, claims, rate * trips)
    share = trips.sum() / len(validation.groups)
    assume(trips.max() < share)
    for group in validation.groups:
        assert abs(group.exposure - share) <= trips.max() * (1 + 1e-12)


# --- the Gini index ---------------------------------------------------------------------------


def test_the_gini_by_hand() -> None:
    # Two vehicles of equal exposure, all claims in the riskier: the curve (0,0) (1/2,0) (1,1),
    # area 1/4, Gini 1/2; ordered the wrong way, -1/2; tied, 0.
    assert ordered_lorenz_gini([1.0, 1.0], [0.0, 3.0], [1.0, 2.0]) == pytest.approx(0.5)
    assert ordered_lorenz_gini([1.0, 1.0], [0.0, 3.0], [2.0, 1.0]) == pytest.approx(-0.5)
    assert ordered_lorenz_gini([1.0, 1.0], [0.0, 3.0], [1.0, 1.0]) == pytest.approx(0.0)


@given(
    st.lists(
        st.tuples(st.floats(0.1, 1e4), st.integers(0, 20), st.floats(1e-6, 1.0)),
        min_size=2,
        max_size=60,
    ),
    st.floats(1e-3, 1e3),
)
def test_the_gini_reverses_with_the_order_and_ignores_the_scale(
    units: list[tuple[float, int, float]], scale: float
) -> None:
    exposure, actual, rate = np.array(units, dtype=np.float64).T
    assume(actual.sum() > 0)
    gini = ordered_lorenz_gini(exposure, actual, rate)
    assert -1.0 <= gini <= 1.0
    # Reversing the order reflects the curve through (1/2, 1/2): 1 - 2(1 - A) = -(1 - 2A).
    assert ordered_lorenz_gini(exposure, actual, -rate) == pytest.approx(-gini, abs=1e-12)
    # Only the order counts (scale multiplies exactly, so the ties are kept).
    assert ordered_lorenz_gini(exposure, actual, rate * scale) == pytest.approx(gini, abs=1e-12)
