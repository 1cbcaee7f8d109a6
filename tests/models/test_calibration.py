"""Calibration to claims (docs/model.md, section 11) against independent references.

References: statsmodels' GLM with b fixed by the offset, a Newton fit of the elastic model
written here, the Poisson tails behind Garwood's interval, simulated fleets with a known kappa
and b, the lognormal's Lorenz curve, scipy's Gamma fit, and mpmath at 50 digits.
"""

from __future__ import annotations

import math
import warnings

import mpmath
import numpy as np
import pytest
from hypothesis import assume, given, reject
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy import stats
from statsmodels.genmod.families import Poisson
from statsmodels.genmod.generalized_linear_model import GLM

from models import (
    InvalidParameterError,
    TrafficExposure,
    calibrate,
    calibrated_claim_frequency,
    claim_frequency,
    claims_validation,
    cross_validate,
    cross_validation_folds,
    fit_baseline,
    fit_elastic,
    fit_proportional,
    fit_severity,
    ordered_lorenz_gini,
    poisson_deviance,
    split_claim_rows,
)

Floats = NDArray[np.float64]
Ints = NDArray[np.int64]

#: The true claims per accident of the simulated fleets.
KAPPA = 0.5


def simulated_fleet(
    rng: np.random.Generator,
    vehicles: int,
    *,
    b: float = 1.0,
    kappa: float = KAPPA,
    rows_per_vehicle: int = 1,
    h0_sigma: float = 0.8,
) -> tuple[Ints, Floats, Ints, Floats]:
    """(vehicle, trips, claims, h0): h0 per vehicle lognormal around 1e-3 with log-sd
    `h0_sigma`, 500 to 3000 trips per row, claims ~ Poisson(kappa trips h0^b)."""
    h_vehicle = np.exp(rng.normal(math.log(1e-3), h0_sigma, vehicles))
    vehicle = np.repeat(np.arange(vehicles), rows_per_vehicle)
    trips = rng.uniform(500.0, 3000.0, vehicle.size)
    h0 = h_vehicle[vehicle]
    claims = rng.poisson(kappa * trips * h0**b)
    return vehicle, trips, claims, h0


def newton_elastic(trips: Floats, claims: Ints, h0: Floats) -> tuple[float, float, float]:
    """(kappa, b, b_se) by Newton's method on the uncentred design [1, log h0], written out:
    score X'(N - m), information X' diag(m) X, b_se from the inverse information."""
    design = np.column_stack((np.ones_like(h0), np.log(h0)))
    params = np.array([math.log(claims.sum() / np.sum(trips * h0)), 1.0])
    for _ in range(100):
        expected = trips * np.exp(design @ params)
        information = design.T @ (expected[:, None] * design)
        step = np.linalg.solve(information, design.T @ (claims - expected))
        params = params + step
        if np.max(np.abs(step)) < 1e-14:
            break
    expected = trips * np.exp(design @ params)
    covariance = np.linalg.inv(design.T @ (expected[:, None] * design))
    return math.exp(params[0]), float(params[1]), math.sqrt(covariance[1, 1])


def deviance_by_hand(claims: Ints, expected: Floats) -> float:
    """2 sum [N log(N/m) - (N - m)], the N = 0 terms written separately."""
    n = claims.astype(np.float64)
    positive = n > 0
    ratio_terms = n[positive] * np.log(n[positive] / expected[positive])
    return float(2.0 * (ratio_terms.sum() - np.sum(n - expected)))


# --- the three fits against references --------------------------------------------------------


def test_closed_form_kappa_is_the_glm_with_b_fixed_at_one() -> None:
    _, trips, claims, h0 = simulated_fleet(np.random.default_rng(1), 400)
    fit = fit_proportional(trips, claims, h0)
    glm = GLM(claims, np.ones((claims.size, 1)), family=Poisson(), offset=np.log(trips * h0))
    reference = glm.fit()
    # IRLS stops when the deviance changes by < 1e-8; its iterate is then exact to ~1e-12.
    assert fit.kappa == pytest.approx(math.exp(reference.params[0]), rel=1e-8)
    # Sums of the same terms in another order: 1e-10 relative.
    assert fit.deviance == pytest.approx(reference.deviance, rel=1e-10)
    assert fit.log_likelihood == pytest.approx(reference.llf, rel=1e-10)
    assert fit.aic == pytest.approx(reference.aic, rel=1e-10)
    assert fit.n_claims == claims.sum()
    assert fit.expected_accidents == pytest.approx(np.sum(trips * h0), rel=1e-12)


def test_the_baseline_is_the_glm_on_exposure_only() -> None:
    _, trips, claims, h0 = simulated_fleet(np.random.default_rng(2), 400)
    fit = fit_baseline(trips, claims)
    reference = GLM(claims, np.ones((claims.size, 1)), family=Poisson(), offset=np.log(trips)).fit()
    assert fit.claims_per_trip == pytest.approx(math.exp(reference.params[0]), rel=1e-8)
    assert fit.deviance == pytest.approx(reference.deviance, rel=1e-10)
    assert fit.aic == pytest.approx(reference.aic, rel=1e-10)
    proportional = fit_proportional(trips, claims, h0)
    assert proportional.deviance_explained == pytest.approx(
        1 - proportional.deviance / reference.deviance, rel=1e-10
    )


def test_the_elastic_fit_is_a_newton_fit_written_here() -> None:
    _, trips, claims, h0 = simulated_fleet(np.random.default_rng(3), 400, b=0.8)
    fit = fit_elastic(trips, claims, h0)
    kappa, b, b_se = newton_elastic(trips, claims, h0)
    # Two Newton-type iterations to the same MLE, one centred: 1e-8 relative holds with
    # orders of magnitude to spare (the steps shrink quadratically).
    assert fit.kappa == pytest.approx(kappa, rel=1e-8)
    assert fit.b == pytest.approx(b, rel=1e-8)
    assert fit.b_se == pytest.approx(b_se, rel=1e-8)
    assert fit.b_ci95_low == pytest.approx(b - 1.959963984540054 * b_se, rel=1e-8)
    assert fit.b_ci95_high == pytest.approx(b + 1.959963984540054 * b_se, rel=1e-8)
    expected = trips * kappa * h0**b
    assert fit.deviance == pytest.approx(deviance_by_hand(claims, expected), rel=1e-9)
    reference = GLM(
        claims,
        np.column_stack((np.ones_like(h0), np.log(h0))),
        family=Poisson(),
        offset=np.log(trips),
    ).fit()
    assert fit.aic == pytest.approx(reference.aic, rel=1e-10)  # the same MLE, summed again


def test_the_lr_test_of_b_equal_1_is_the_deviance_difference() -> None:
    _, trips, claims, h0 = simulated_fleet(np.random.default_rng(4), 400, b=0.8)
    elastic = fit_elastic(trips, claims, h0)
    proportional = fit_proportional(trips, claims, h0)
    lr = proportional.deviance - elastic.deviance
    assert elastic.lr_statistic == pytest.approx(lr, rel=1e-9)  # two deviances, each 1e-10
    assert elastic.p_value_b_equals_1 == pytest.approx(stats.chi2.sf(lr, 1), rel=1e-8)
    # Nested at b = 1 and at b = 0 (the baseline): the elastic deviance is below both.
    assert elastic.deviance <= proportional.deviance
    assert elastic.deviance <= fit_baseline(trips, claims).deviance


@pytest.mark.parametrize("n_claims", [0, 1, 7, 250])
def test_the_kappa_interval_inverts_the_poisson_tails(n_claims: int) -> None:
    """Garwood: at the upper end P(sum N <= n) = 2.5%, at the lower P(sum N >= n) = 2.5%,
    checked on scipy's Poisson tails rather than the chi-square quantiles the module uses."""
    trips = np.array([1000.0, 3000.0])
    h0 = np.array([1e-3, 2e-3])  # sum mu = 7
    claims = np.array([n_claims // 2, n_claims - n_claims // 2])
    fit = fit_proportional(trips, claims, h0)
    assert fit.kappa == pytest.approx(n_claims / 7.0, rel=1e-15)
    # 1e-10: chi2.ppf's inversion error, seen through the Poisson tail.
    assert stats.poisson.cdf(n_claims, 7.0 * fit.kappa_ci95_high) == pytest.approx(0.025, rel=1e-8)
    if n_claims == 0:
        assert fit.kappa_ci95_low == 0.0
        assert fit.kappa_ci95_high == pytest.approx(-math.log(0.025) / 7.0, rel=1e-12)
    else:
        assert stats.poisson.sf(n_claims - 1, 7.0 * fit.kappa_ci95_low) == pytest.approx(
            0.025, rel=1e-8
        )


# --- simulation -------------------------------------------------------------------------------


def test_kappas_interval_covers_the_true_kappa_in_95_percent_of_fleets() -> None:
    """1000 fleets of 300 vehicles (about 360 claims each) with kappa = 0.5, b = 1. Garwood's
    coverage at each fleet's true mean total is computed exactly from the Poisson pmf (it is
    conservative: a little above 95%); the observed rate must lie within 4 binomial sd of its
    average (sd = 0.0066 at 1000 fleets, so the band is about +-0.026)."""
    rng = np.random.default_rng(11)
    reps = 1000
    covered = 0
    promised = np.empty(reps)
    totals = np.arange(2000)  # sum N of these fleets stays far below 2000
    low, high = 0.5 * stats.chi2.ppf(0.025, 2 * totals), 0.5 * stats.chi2.ppf(0.975, 2 * totals + 2)
    for r in range(reps):
        _, trips, claims, h0 = simulated_fleet(rng, 300)
        fit = fit_proportional(trips, claims, h0)
        covered += fit.kappa_ci95_low <= KAPPA <= fit.kappa_ci95_high
        mean_total = KAPPA * fit.expected_accidents
        inside = (low <= mean_total) & (mean_total <= high)
        promised[r] = stats.poisson.pmf(totals[inside], mean_total).sum()
    level = float(promised.mean())
    assert 0.95 <= level <= 0.96
    rate = covered / reps
    assert abs(rate - level) <= 4 * math.sqrt(level * (1 - level) / reps)
    assert 0.92 <= rate <= 0.98


def test_the_lr_test_of_b_equal_1_rejects_5_percent_of_proportional_fleets() -> None:
    """1000 fleets with b = 1: the LR test at 5% rejects within 4 binomial sd of 5%
    (sd = 0.0069, band 0.022..0.078); the chi-square(1) law is asymptotic, at ~360 claims."""
    rng = np.random.default_rng(12)
    reps = 1000
    rejected = sum(
        fit_elastic(*simulated_fleet(rng, 300)[1:]).p_value_b_equals_1 < 0.05 for _ in range(reps)
    )
    assert abs(rejected / reps - 0.05) <= 4 * math.sqrt(0.05 * 0.95 / reps)


def test_a_fleet_with_b_one_half_is_detected() -> None:
    """200 fleets of 300 vehicles with true b = 0.5, kappa set for the b = 1 fleets' claims at
    the median h0 (about 280 claims a fleet): b's standard error is about 0.075, so b = 1 is
    6.7 of them away and p < 0.01 should fail in far under 1% of fleets."""
    rng = np.random.default_rng(13)
    kappa = KAPPA * math.sqrt(1e-3)  # the same claims at the median h0 as the b = 1 fleets
    reps = 200
    p_values = np.array(
        [
            fit_elastic(*simulated_fleet(rng, 300, b=0.5, kappa=kappa)[1:]).p_value_b_equals_1
            for _ in range(reps)
        ]
    )
    assert np.mean(p_values < 0.01) >= 0.99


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
    for k in range(5):
        test, train = folds == k, folds != k
        kappa = claims[train].sum() / np.sum(trips[train] * h0[train])
        rate = claims[train].sum() / trips[train].sum()
        kappa_e, b, _ = newton_elastic(trips[train], claims[train], h0[train])
        totals["proportional"] += deviance_by_hand(claims[test], kappa * trips[test] * h0[test])
        totals["baseline"] += deviance_by_hand(claims[test], rate * trips[test])
        totals["elastic"] += deviance_by_hand(claims[test], kappa_e * trips[test] * h0[test] ** b)
    assert (result.folds, result.seed) == (5, 3)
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
    assert math.isfinite(result.proportional)


# --- properties of the fits -------------------------------------------------------------------


@st.composite
def small_fleets(draw: st.DrawFn) -> tuple[Floats, Ints, Floats]:
    n = draw(st.integers(3, 40))
    trips = np.array(draw(st.lists(st.floats(1.0, 1e4), min_size=n, max_size=n)))
    claims = np.array(draw(st.lists(st.integers(0, 30), min_size=n, max_size=n)))
    h0 = np.array(draw(st.lists(st.floats(1e-6, 1.0), min_size=n, max_size=n)))
    return trips, claims, h0


@given(small_fleets(), st.floats(1e-3, 1.0))
def test_the_fits_are_nested_and_only_h0s_scale_moves_kappa(
    fleet: tuple[Floats, Ints, Floats], scale: float
) -> None:
    trips, claims, h0 = fleet
    try:
        elastic = fit_elastic(trips, claims, h0)
    except InvalidParameterError:
        reject()  # no elastic MLE (tested on its own below)
    proportional = fit_proportional(trips, claims, h0)
    baseline = fit_baseline(trips, claims)
    # Nested at b = 1 and b = 0; 1e-9 relative covers IRLS's stop on the deviance (1e-8).
    tolerance = 1e-8 + 1e-9 * proportional.deviance
    assert 0.0 <= elastic.deviance <= proportional.deviance + tolerance
    assert elastic.deviance <= baseline.deviance + tolerance
    assert proportional.deviance >= 0.0
    scaled = fit_proportional(trips, claims, h0 * scale)
    assert scaled.kappa == pytest.approx(proportional.kappa / scale, rel=1e-12)
    assert scaled.deviance == pytest.approx(proportional.deviance, rel=1e-9, abs=1e-9)
    assert scaled.kappa_ci95_high == pytest.approx(proportional.kappa_ci95_high / scale, rel=1e-12)
    # The elastic model reparametrises: b stays, kappa h0^b stays.
    rescaled = fit_elastic(trips, claims, h0 * scale)
    assert rescaled.b == pytest.approx(elastic.b, rel=1e-6, abs=1e-6)
    assert rescaled.deviance == pytest.approx(elastic.deviance, rel=1e-6, abs=1e-7)


def test_an_exact_fit_passes_without_a_warning() -> None:
    """Claims in proportion to trips x h0 exactly: the elastic fit is exact (deviance 0),
    which statsmodels reports as 'perfect separation or prediction'. It is a finite MLE, and
    no warning leaks."""
    trips = np.full(3, 1000.0)
    h0 = np.array([1e-3, 2e-3, 4e-3])
    claims = np.array([1, 2, 4])  # b = 1, kappa = 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fit = fit_elastic(trips, claims, h0)
    # The IRLS steps stop below 1e-10: 1e-8 relative.
    assert fit.b == pytest.approx(1.0, rel=1e-8)
    assert fit.kappa == pytest.approx(1.0, rel=1e-8)
    assert fit.deviance == pytest.approx(0.0, abs=1e-12)
    assert fit.p_value_b_equals_1 == pytest.approx(1.0)


def test_claims_at_one_interior_h0_still_have_an_mle() -> None:
    """The structural rule: one claimed h0 is fatal only at the fleet's extremes. With log h0
    equally spaced and the claims in the middle, symmetry puts the MLE at b = 0 and
    kappa = 3 claims / 3000 trips."""
    trips = np.full(3, 1000.0)
    h0 = np.array([1e-3, 2e-3, 4e-3])
    claims = np.array([0, 3, 0])
    fit = fit_elastic(trips, claims, h0)
    kappa, _, b_se = newton_elastic(trips, claims, h0)
    assert fit.b == pytest.approx(0.0, abs=1e-12)  # Brent's root to 1e-14, polished by IRLS
    assert fit.kappa == pytest.approx(1e-3, rel=1e-12)
    assert fit.kappa == pytest.approx(kappa, rel=1e-8)  # as in the Newton comparison above
    assert fit.b_se == pytest.approx(b_se, rel=1e-8)


@pytest.mark.parametrize(
    ("claims", "h0", "field", "reason"),
    [
        ([0, 0, 0], [1e-3, 2e-3, 4e-3], "claim_count", "no claims"),
        ([1, 2, 0], [2e-3, 2e-3, 2e-3], "h0", "same h0"),
        ([0, 1, 5], [1e-3, 4e-3, 4e-3], "claim_count", r"largest h0: b's MLE is \+inf"),
        ([2, 0, 0], [1e-3, 2e-3, 4e-3], "claim_count", "smallest h0: b's MLE is -inf"),
        ([2, 1], [1e-3, 2e-3], "exposure_trips", "at least 3 rows"),
    ],
)
def test_data_without_an_elastic_mle_are_refused(
    claims: list[int], h0: list[float], field: str, reason: str
) -> None:
    with pytest.raises(InvalidParameterError, match=reason) as caught:
        fit_elastic([1000.0] * len(claims), claims, h0)
    assert caught.value.field == field


# --- severity ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("shape", "n"), [(0.4, 30), (2.0, 200), (35.0, 1000)])
def test_the_gamma_fit_is_scipys(shape: float, n: int) -> None:
    amounts = np.random.default_rng(41).gamma(shape, 1500.0, n)
    fit = fit_severity(amounts)
    ref_shape, ref_loc, ref_scale = stats.gamma.fit(amounts, floc=0)
    assert ref_loc == 0
    # scipy solves the same equation with brentq's default tolerance (2e-12 absolute).
    assert fit.shape == pytest.approx(ref_shape, rel=1e-9)
    assert fit.scale == pytest.approx(ref_scale, rel=1e-9)
    assert fit.mean == pytest.approx(amounts.mean(), rel=1e-14)
    assert fit.cv == pytest.approx(1 / math.sqrt(fit.shape), rel=1e-14)
    assert fit.n_amounts == n
    assert fit.mean_ci95_low < fit.mean < fit.mean_ci95_high
    assert fit.cv_ci95_low < fit.cv < fit.cv_ci95_high


def test_close_amounts_keep_their_shape_to_50_digits() -> None:
    """Amounts within 1e-6 of each other (shape ~ 1.7e12): the module's shape and intervals
    against mpmath at 50 digits. The textbook log(mean) - mean(log) in float64 is 0.2% off
    here; the module's is 5e-11 off."""
    amounts = 1000.0 * (1.0 + 1e-6 * np.random.default_rng(42).standard_normal(50))
    fit = fit_severity(amounts)
    mpmath.mp.dps = 50
    xs = [mpmath.mpf(float(x)) for x in amounts]
    mean = sum(xs) / len(xs)
    s = mpmath.log(mean) - sum(mpmath.log(x) for x in xs) / len(xs)
    start = 1 / (2 * s)
    shape = mpmath.findroot(lambda k: mpmath.log(k) - mpmath.digamma(k) - s, start)
    # 1e-9: the float64 mean and x / mean - 1 carry 1e-16 against deviations of 1e-6, which
    # is 1e-10 of s.
    assert fit.shape == pytest.approx(float(shape), rel=1e-9)
    information = len(xs) * (mpmath.psi(1, shape) - 1 / shape)
    se_log_cv = 1 / (2 * shape * mpmath.sqrt(information))
    assert fit.cv_ci95_high / fit.cv == pytest.approx(
        float(mpmath.exp(1.959963984540054 * se_log_cv)), rel=1e-9
    )


def test_the_mean_interval_covers_in_95_percent_of_samples() -> None:
    """2000 samples of 200 amounts from a Gamma of shape 1.5: the Wald interval on the log
    scale covers the mean within 4 binomial sd (0.0049) of 95% (it runs a little low in small
    samples: 0.94 at 50 amounts, which is why the test uses 200)."""
    rng = np.random.default_rng(43)
    reps, true_mean, true_cv = 2000, 1.5 * 2000.0, 1 / math.sqrt(1.5)
    covered_mean = covered_cv = 0
    for _ in range(reps):
        fit = fit_severity(rng.gamma(1.5, 2000.0, 200))
        covered_mean += fit.mean_ci95_low <= true_mean <= fit.mean_ci95_high
        covered_cv += fit.cv_ci95_low <= true_cv <= fit.cv_ci95_high
    band = 4 * math.sqrt(0.95 * 0.05 / reps)
    assert abs(covered_mean / reps - 0.95) <= band
    assert abs(covered_cv / reps - 0.95) <= band


@pytest.mark.parametrize(
    ("amounts", "field", "reason"),
    [
        ([1200.0], "claim_amounts", "at least 2"),
        ([500.0, 500.0, 500.0], "claim_amounts", "all amounts are equal"),
        ([500.0, 0.0, 700.0], "claim_amounts[1]", "> 0"),
        ([500.0, -3.0], "claim_amounts[1]", "> 0"),
        ([500.0, math.nan], "claim_amounts[1]", "finite"),
        ([], "claim_amounts", "at least one row"),
    ],
)
def test_amounts_the_gamma_cannot_fit_are_refused(
    amounts: list[float], field: str, reason: str
) -> None:
    with pytest.raises(InvalidParameterError, match=reason) as caught:
        fit_severity(amounts)
    assert caught.value.field == field


# --- rows in and out --------------------------------------------------------------------------


def test_rows_without_h0_or_trips_are_split_off_with_the_reason() -> None:
    trips = [1000.0, 0.0, 800.0, 500.0, 0.0]
    claims = [1, 0, 2, 0, 0]
    h0 = [1e-3, 1e-3, 0.0, 2e-3, 0.0]
    split = split_claim_rows(trips, claims, h0)
    assert split.kept.tolist() == [0, 3]
    assert split.excluded.tolist() == [1, 2, 4]
    assert split.reasons == ("no_exposure", "h0_zero", "no_exposure")
    assert split.excluded_claims == 2
    with pytest.raises(InvalidParameterError, match="no trips cannot have 3 claims") as caught:
        split_claim_rows([1000.0, 0.0], [0, 3], [1e-3, 1e-3])
    assert caught.value.field == "exposure_trips[1]"


VEHICLE = [1, 1, 2, 3, 4, 5]
TRIPS = [1000.0, 1200.0, 800.0, 900.0, 1500.0, 700.0]
CLAIMS = [1, 0, 2, 1, 3, 0]
H0 = [1e-3, 1e-3, 2e-3, 1.5e-3, 3e-3, 0.5e-3]


def replaced(column: list[float] | list[int], index: int, value: float) -> list[float]:
    values = [float(v) for v in column]
    values[index] = value
    return values


@pytest.mark.parametrize(
    ("arguments", "field"),
    [
        ((VEHICLE, TRIPS, replaced(CLAIMS, 3, -1), H0), "claim_count[3]"),
        ((VEHICLE, TRIPS, replaced(CLAIMS, 3, 1.5), H0), "claim_count[3]"),
        ((VEHICLE, TRIPS, replaced(CLAIMS, 0, math.nan), H0), "claim_count[0]"),
        ((VEHICLE, replaced(TRIPS, 2, 0.0), CLAIMS, H0), "exposure_trips[2]"),
        ((VEHICLE, replaced(TRIPS, 1, 0.0), CLAIMS, H0), "exposure_trips[1]"),
        ((VEHICLE, replaced(TRIPS, 1, -5.0), CLAIMS, H0), "exposure_trips[1]"),
        ((VEHICLE, replaced(TRIPS, 4, math.nan), CLAIMS, H0), "exposure_trips[4]"),
        ((VEHICLE, TRIPS, CLAIMS, replaced(H0, 5, math.nan)), "h0[5]"),
        ((VEHICLE, TRIPS, CLAIMS, replaced(H0, 5, 0.0)), "h0[5]"),
        ((VEHICLE, TRIPS, CLAIMS, replaced(H0, 2, 1.5)), "h0[2]"),
        ((VEHICLE, TRIPS, CLAIMS[:-1], H0), "claim_count"),
        ((VEHICLE, TRIPS, CLAIMS, H0[:-1]), "h0"),
        ((VEHICLE[:-1], TRIPS, CLAIMS, H0), "vehicle"),
        (([1.0, 1.0, 2.0, math.nan, 4.0, 5.0], TRIPS, CLAIMS, H0), "vehicle[3]"),
        ((VEHICLE, [], [], []), "exposure_trips"),
    ],
)
def test_bad_rows_are_refused_by_name(
    arguments: tuple[list[float], list[float], list[float], list[float]], field: str
) -> None:
    with pytest.raises(InvalidParameterError) as caught:
        calibrate(*arguments, folds=2)
    assert caught.value.field == field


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


TRAFFIC = [
    TrafficExposure(share=0.25, accident_probability=1e-4, expected_trip_s=300.0),
    TrafficExposure(share=0.75, accident_probability=4e-4, expected_trip_s=500.0),
]


def test_the_frequency_rule_of_either_model() -> None:
    proportional = calibrated_claim_frequency(TRAFFIC, kappa=0.6, trips_per_year=1000.0)
    assert proportional == claim_frequency(TRAFFIC, trips_per_year=1000.0, claims_per_crash=0.6)
    elastic = calibrated_claim_frequency(TRAFFIC, kappa=0.02, b=0.5, driving_hours_per_year=200.0)
    # 200 h over a mean trip of 450 s is 1600 trips; a few roundings: 1e-14.
    by_hand = 0.02 * 1600 * (0.25 * 1e-4**0.5 + 0.75 * 4e-4**0.5)
    assert elastic.expected_claims_per_year == pytest.approx(by_hand, rel=1e-14)
    assert elastic.trips_per_year == pytest.approx(1600.0, rel=1e-14)
    with pytest.raises(InvalidParameterError) as caught:
        calibrated_claim_frequency(TRAFFIC, kappa=0.6, b=-0.5, trips_per_year=1000.0)
    assert caught.value.field == "b"
    with pytest.raises(InvalidParameterError) as caught:
        calibrated_claim_frequency(TRAFFIC, kappa=-1.0, b=0.5, trips_per_year=1000.0)
    assert caught.value.field == "claims_per_crash"


def test_a_calibration_prices_by_its_own_model() -> None:
    rng = np.random.default_rng(52)
    vehicle, trips, claims, h0 = simulated_fleet(rng, 60, b=0.8)
    calibration = calibrate(vehicle, trips, claims, h0, model="elastic")
    frequency = calibration.claim_frequency(TRAFFIC, trips_per_year=1000.0)
    by_hand = (
        calibration.elastic.kappa * 1000 * (0.25 * 1e-4**calibration.b + 0.75 * 4e-4**calibration.b)
    )
    assert frequency.expected_claims_per_year == pytest.approx(by_hand, rel=1e-14)


def test_the_deviance_of_impossible_predictions_is_infinite() -> None:
    assert poisson_deviance([0, 2], [0.0, 1.0]) == pytest.approx(2 * (2 * math.log(2) - 1))
    assert poisson_deviance([1, 2], [0.0, 1.0]) == math.inf
