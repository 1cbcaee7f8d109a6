"""The fleet's long-run mean h0 and a prior's balance (models.balance): each vehicle's h0 against
the exit solver and against simulation truth, the selection by trips, the interval by hand, and
(long) the interval's coverage of a generator's population mean over 200 simulated fleets."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from numpy.polynomial import legendre

from models import RiskChain, StateSpace, balance, exit_analysis, simulate_trips
from models.balance import (
    Balance,
    FleetMeanH0,
    fleet_mean_h0,
    h0_estimates,
    h0_of_parts,
)
from models.credibility import PARTS, PartCounts
from models.errors import InvalidParameterError

SPACE = StateSpace.from_config()
P0, P3 = 0.9, 0.02


def vehicle(alpha: float, beta: float, trips: int, seed: int) -> PartCounts:
    chain = RiskChain.from_parameters(SPACE, alpha=alpha, beta=beta, p0=P0, p3=P3)
    return PartCounts.of(simulate_trips(chain, trips, seed=seed).counts())


def true_h0(alpha: float, beta: float) -> float:
    return exit_analysis(RiskChain.from_parameters(SPACE, alpha=alpha, beta=beta, p0=P0, p3=P3)).h0


@pytest.mark.parametrize(
    ("alpha", "beta", "p0", "p3"),
    [
        (0.03, 0.15, 0.9, 0.02),
        (0.12, 0.40, 0.5, 0.3),
        (0.07, 0.0, 0.99, 0.001),
        (0.2, 0.7, 0.0, 0.5),
    ],
)
def test_h0_of_parts_is_the_exit_solvers_h0(
    alpha: float, beta: float, p0: float, p3: float
) -> None:
    chain = RiskChain.from_parameters(SPACE, alpha=alpha, beta=beta, p0=p0, p3=p3)
    gamma = alpha + beta
    got = h0_of_parts(SPACE, np.array(gamma), np.array(alpha / gamma), np.array(p3), np.array(p0))
    assert float(got) == pytest.approx(exit_analysis(chain).h0, rel=1e-12)


def test_a_vehicles_estimate_takes_off_the_mles_bias_at_twenty_trips() -> None:
    """Over 300 vehicles of 20 trips at one truth: the plug-in of the parts' proportions sits
    about 6% above the truth, the bias-corrected estimate within 4% of it (its own Monte Carlo
    error about 2%)."""
    alpha, beta = 0.06, 0.25
    truth = true_h0(alpha, beta)
    vehicles = [vehicle(alpha, beta, 20, seed) for seed in range(300)]
    plug_in = []
    for parts in vehicles:
        q = [np.array(parts.part(name)[0] / parts.part(name)[1]) for name in PARTS]
        plug_in.append(float(h0_of_parts(SPACE, *q)))
    corrected = h0_estimates(SPACE, vehicles, np.random.default_rng(11))
    assert np.mean(plug_in) / truth > 1.04
    assert np.mean(corrected) / truth == pytest.approx(1.0, abs=0.04)


def test_with_counts_that_pin_every_part_the_estimate_is_h0_at_them() -> None:
    parts = PartCounts(
        gamma=(31_000_000, 100_000_000),
        theta=(19_000_000, 97_000_000),
        p3=(200_000, 10_000_000),
        p0=(8_000_000, 9_800_000),
    )
    gamma, theta = 0.31, 19 / 97
    p3 = (200_000 - 1) / (10_000_000 - 1)
    expected = float(
        h0_of_parts(SPACE, np.array(gamma), np.array(theta), np.array(p3), np.array(8 / 9.8))
    )
    (got,) = h0_estimates(SPACE, [parts], np.random.default_rng(0))
    assert got == pytest.approx(expected, rel=1e-3)


def test_a_vehicle_with_too_few_counts_is_refused_naming_it_and_the_part() -> None:
    enough = PartCounts(gamma=(3, 40), theta=(1, 3), p3=(2, 50), p0=(40, 49))
    short = PartCounts(gamma=(3, 40), theta=(1, 3), p3=(1, 50), p0=(40, 49))
    with pytest.raises(InvalidParameterError, match=r"vehicles\[1\]\.p3"):
        h0_estimates(SPACE, [enough, short], np.random.default_rng(0))


def test_estimates_made_in_blocks_are_each_vehicles_own(monkeypatch: pytest.MonkeyPatch) -> None:
    """A vehicle's estimate does not depend on which others share its block: all six in one
    block, in blocks of four and two, and one at a time agree within their Monte Carlo error
    (different streams, so not exactly)."""
    draws = 20_000
    vehicles = [vehicle(0.05, 0.3, 20, seed) for seed in range(6)]
    runs = []
    for per_block in (6, 4, 1):
        monkeypatch.setattr(balance, "_REDRAWN_POINTS", per_block * draws)
        runs.append(h0_estimates(SPACE, vehicles, np.random.default_rng(per_block), draws=draws))
    for run in runs[1:]:
        assert np.allclose(run, runs[0], rtol=0.02)


def test_a_fleet_whose_estimates_do_not_spread_is_refused() -> None:
    """Vehicles that never erred (alpha = 0) all estimate h0 = 0 exactly: there is no mean to
    measure a price against, and no interval (its t would be 0 / 0)."""
    never_erred = PartCounts(gamma=(300, 1000), theta=(0, 300), p3=(20, 400), p0=(300, 380))
    fleet = [(never_erred, 20)] * 30
    with pytest.raises(InvalidParameterError, match="no spread"):
        fleet_mean_h0(SPACE, fleet, seed=0)


def test_the_interval_of_a_lopsided_fleet_stays_within_zero_and_one() -> None:
    """29 careful vehicles and one reckless one: the bootstrap-t's ends fall outside what a
    probability can be, and are cut to [0, 1]; the ratio's upper end is then unknown."""
    fleet = [(vehicle(0.01, 0.3, 20, seed), 20) for seed in range(29)]
    fleet.append((vehicle(0.15, 0.3, 20, 99), 20))
    got = fleet_mean_h0(SPACE, fleet, seed=3)
    assert 0.0 <= got.low <= got.mean <= got.high <= 1.0
    balance_figure = Balance(predictive_mean=got.mean, fleet=got)
    low, high = balance_figure.ratio_interval
    assert low <= 1.0
    assert high is None or high >= 1.0


def small_fleet(seed: int, n_thick: int = 32) -> list[tuple[PartCounts, int]]:
    rng = np.random.default_rng(seed)
    fleet = []
    for _ in range(n_thick):
        trips = int(rng.integers(20, 41))
        alpha, beta = rng.uniform(0.03, 0.12), rng.uniform(0.15, 0.40)
        fleet.append((vehicle(alpha, beta, trips, int(rng.integers(2**32))), trips))
    return fleet


def test_the_fleet_mean_is_the_mean_of_the_selected_vehicles_estimates() -> None:
    """Vehicles of fewer than `min_trips` trips are left out whatever their counts; the mean
    and its standard error are the selected vehicles' own, reproduced by hand."""
    fleet = small_fleet(3)
    thin = [(vehicle(0.3, 0.2, 2, seed), 2) for seed in range(5)]  # costly, and left out
    got = fleet_mean_h0(SPACE, [*thin, *fleet], seed=9)
    assert got == fleet_mean_h0(SPACE, fleet, seed=9)
    stream = np.random.default_rng(np.random.SeedSequence(9).spawn(2)[0])
    values = h0_estimates(SPACE, [parts for parts, _ in fleet], stream)
    assert got.n_vehicles == len(fleet)
    assert got.mean == pytest.approx(float(values.mean()), rel=1e-12)
    assert got.standard_error == pytest.approx(
        float(values.std(ddof=1)) / math.sqrt(values.size), rel=1e-12
    )
    assert got.low < got.mean < got.high


def test_a_fleet_with_too_few_vehicles_of_enough_trips_is_refused() -> None:
    fleet = small_fleet(4, n_thick=12)
    with pytest.raises(InvalidParameterError, match="fleet"):
        fleet_mean_h0(SPACE, fleet, seed=1, min_vehicles=13)
    with pytest.raises(InvalidParameterError, match="fleet"):
        fleet_mean_h0(SPACE, fleet, seed=1, min_trips=100)


def test_the_interval_reaches_further_towards_the_few_costly_vehicles() -> None:
    """h0 over a fleet is skewed to the right, so the bootstrap-t interval's upper side is the
    longer one, where a normal interval would be symmetric."""
    got = fleet_mean_h0(SPACE, small_fleet(5, n_thick=40), seed=2)
    assert got.high - got.mean > got.mean - got.low


def test_balance_is_the_predictive_mean_over_the_fleets() -> None:
    fleet = FleetMeanH0(
        mean=2e-4, standard_error=3e-5, low=1.5e-4, high=2.8e-4, n_vehicles=50, min_trips=20
    )
    figures = Balance(predictive_mean=6e-4, fleet=fleet)
    assert figures.ratio == pytest.approx(3.0)
    assert figures.ratio_interval == pytest.approx((6e-4 / 2.8e-4, 6e-4 / 1.5e-4))
    at_zero = Balance(predictive_mean=6e-4, fleet=replace(fleet, low=0.0))
    assert at_zero.ratio_interval == (6e-4 / 2.8e-4, None)


def population_mean_h0() -> float:
    """E[h0] over alpha ~ U(0.03, 0.12), beta ~ U(0.15, 0.40) independent, by a 64 x 64
    Gauss-Legendre rule."""
    x, w = legendre.leggauss(64)
    alpha = np.add.outer(0.03 + (x + 1) / 2 * 0.09, np.zeros(64))
    beta = np.add.outer(np.zeros(64), 0.15 + (x + 1) / 2 * 0.25)
    h0 = h0_of_parts(
        SPACE, alpha + beta, alpha / (alpha + beta), np.full((64, 64), P3), np.full((64, 64), P0)
    )
    return float(np.sum(np.outer(w, w) / 4 * h0))


@pytest.mark.long
def test_the_interval_covers_the_generators_mean_in_about_95_of_200_fleets() -> None:
    """200 fleets of 60 to 120 vehicles of 20 to 80 trips, alpha and beta uniform (the issue's
    first fleet): the 95% interval covers the population mean in 181 to 197 of them (the
    binomial's 99.9% range at 0.95). The normal interval, mean plus or minus 1.96 standard
    errors, covered 179 (and 175 on the vehicles' exact h0s: the skew, not the estimates)."""
    population = population_mean_h0()
    covered = 0
    for fleet_seed in range(1, 201):
        rng = np.random.default_rng(fleet_seed)
        fleet = []
        for _ in range(int(rng.integers(60, 121))):
            alpha, beta = rng.uniform(0.03, 0.12), rng.uniform(0.15, 0.40)
            trips = int(rng.integers(20, 81))
            fleet.append((vehicle(alpha, beta, trips, int(rng.integers(2**32))), trips))
        mean = fleet_mean_h0(SPACE, fleet, seed=fleet_seed)
        covered += mean.low <= population <= mean.high
    assert 181 <= covered <= 197, covered
