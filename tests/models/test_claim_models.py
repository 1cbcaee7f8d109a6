"""The three claim models (docs/model.md, section 11) against independent references.

References: statsmodels' GLM with b fixed by the offset, a Newton fit of the elastic model
written out (`tests.models.claim_fleets`), the Poisson tails behind Garwood's interval, and
simulated fleets with a known kappa and b.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, reject
from hypothesis import strategies as st
from scipy import stats
from statsmodels.genmod.families import Poisson
from statsmodels.genmod.generalized_linear_model import GLM

from models import (
    InvalidParameterError,
    fit_baseline,
    fit_elastic,
    fit_proportional,
    poisson_deviance,
)
from tests.models.claim_fleets import (
    KAPPA,
    Floats,
    Ints,
    deviance_by_hand,
    newton_elastic,
    simulated_fleet,
)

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


def test_the_deviance_of_impossible_predictions_is_infinite() -> None:
    assert poisson_deviance([0, 2], [0.0, 1.0]) == pytest.approx(2 * (2 * math.log(2) - 1))
    assert poisson_deviance([1, 2], [0.0, 1.0]) == math.inf
