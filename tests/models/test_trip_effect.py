"""A driver's accidents per trip averaged over its trip law (models.trip_effect, through
models.posterior): nothing changes without a correlation, the rule converges, and the mean
matches draws priced through the chain's own bands."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import special

from models import FleetPrior, PartCorrelation, PricingPosterior, StateSpace, TransitionCounts
from models.balance import h0_of_parts, predictive_mean_h0
from models.credibility import BetaPrior, VehiclePosterior
from models.errors import InvalidParameterError
from models.trip_effect import TripEffect

SPACE = StateSpace.from_config()
#: A driver of twenty-odd trips: its parts pinned to a few per cent.
DRIVER = VehiclePosterior(
    gamma=BetaPrior(330.0, 670.0),
    theta=BetaPrior(60.0, 240.0),
    p3=BetaPrior(40.0, 360.0),
    p0=BetaPrior(800.0, 200.0),
    credibility={},
)
VARYING = TripEffect(gamma_rho=0.002, theta_rho=0.012)


def test_without_a_correlation_the_figures_are_those_without_a_trip_law() -> None:
    plain = PricingPosterior(SPACE, DRIVER, (1.0,))
    still = PricingPosterior(SPACE, DRIVER, (1.0,), trips=TripEffect())
    assert still.frequency() == plain.frequency()
    assert still.band([3, 1]) == plain.band([3, 1])


def test_the_trip_law_has_the_variance_its_correlation_says() -> None:
    gamma_t, theta_t, weights = VARYING.trip_points(np.array(0.3), np.array(0.2))
    assert weights.sum() == pytest.approx(1.0)
    variance = np.dot(weights, (special.logit(theta_t) - special.logit(0.2)) ** 2)
    assert variance == pytest.approx(0.012 / (0.2 * 0.8), rel=1e-12)
    moved = np.dot(weights, (special.logit(gamma_t) - special.logit(0.3)) ** 2)
    assert moved == pytest.approx(0.002 / (0.3 * 0.7), rel=1e-12)


def test_varying_trips_cost_more_than_the_drivers_point_and_the_rule_converges() -> None:
    plain = PricingPosterior(SPACE, DRIVER, (1.0,)).frequency().mean
    varying = PricingPosterior(SPACE, DRIVER, (1.0,), trips=VARYING).frequency().mean
    finer = (
        PricingPosterior(SPACE, DRIVER, (1.0,), trips=TripEffect(0.002, 0.012, nodes=12))
        .frequency()
        .mean
    )
    assert varying > 1.2 * plain  # convexity: h0 grows about as alpha^(D - c)
    assert abs(varying - finer) / finer < 1e-3


def test_the_mean_over_trips_is_the_mean_of_draws_priced_through_the_bands() -> None:
    rng = np.random.default_rng(4)
    n = 400_000
    gamma = rng.beta(DRIVER.gamma.a, DRIVER.gamma.b, n)
    theta = rng.beta(DRIVER.theta.a, DRIVER.theta.b, n)
    p3 = rng.beta(DRIVER.p3.a, DRIVER.p3.b, n)
    p0 = rng.beta(DRIVER.p0.a, DRIVER.p0.b, n)
    z = rng.standard_normal(n)  # one trip per draw: the same z moves gamma and theta

    def spread(p: np.ndarray, rho: float) -> np.ndarray:
        moved: np.ndarray = special.expit(special.logit(p) + np.sqrt(rho / (p * (1 - p))) * z)
        return moved

    h = h0_of_parts(SPACE, spread(gamma, 0.002), spread(theta, 0.012), p3, p0)
    model = PricingPosterior(SPACE, DRIVER, (1.0,), trips=VARYING).frequency()
    assert abs(model.mean - h.mean()) < 4 * h.std() / np.sqrt(n)
    band = PricingPosterior(SPACE, DRIVER, (1.0,), trips=VARYING).band([5])
    assert band.q05 < model.mean < band.q95


def test_a_correlation_of_one_or_a_draw_at_the_edge_still_prices() -> None:
    """rho = 1 (every trial of a trip alike: the method of moments' clip) and a gamma drawn
    at 0 give finite figures, not NaN."""
    gamma_t, theta_t, _ = TripEffect(1.0, 1.0).trip_points(np.array([0.0, 0.3]), np.array(0.2))
    for moved in (gamma_t, theta_t):
        assert np.all(np.isfinite(moved))
        assert np.all((moved >= 0) & (moved <= 1))
    figures = PricingPosterior(SPACE, DRIVER, (1.0,), trips=TripEffect(1.0, 1.0)).frequency()
    assert 0.0 < figures.mean < 1.0


def test_a_trip_law_is_refused_with_an_override() -> None:
    with pytest.raises(InvalidParameterError, match="trips"):
        PricingPosterior(SPACE, DRIVER, (1.0,), alpha=0.05, trips=VARYING)
    with pytest.raises(InvalidParameterError, match="theta_rho"):
        TripEffect(theta_rho=1.5)


def test_a_priors_trip_law_is_its_gamma_and_theta_correlations() -> None:
    parts = {"gamma": DRIVER.gamma, "theta": DRIVER.theta, "p3": DRIVER.p3, "p0": DRIVER.p0}
    plain = FleetPrior.of(parts)
    assert plain.trip_effect() is None
    varying = FleetPrior.of(
        parts,
        {
            "theta": PartCorrelation(rho=0.012, trials_per_trip=90.0),
            "p0": PartCorrelation(rho=0.5, trials_per_trip=900.0),  # p0 has no trip law
        },
    )
    assert varying.trip_effect() == TripEffect(gamma_rho=0.0, theta_rho=0.012)
    # A new vehicle is priced over the trip law too.
    expected = PricingPosterior(
        SPACE, varying.posterior(TransitionCounts.zeros(SPACE)), (1.0,), trips=varying.trip_effect()
    ).frequency()
    assert predictive_mean_h0(varying, SPACE) == expected.mean > predictive_mean_h0(plain, SPACE)
