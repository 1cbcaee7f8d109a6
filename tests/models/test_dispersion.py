"""Between-trip dispersion (models.dispersion): the statistic against Pearson's test done by hand,
its level and power on simulated trips, rho against simulation truth, and the design effect."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from models import RiskChain, StateSpace, simulate_trips
from models.credibility import PARTS, trip_part_counts
from models.dispersion import (
    DISPERSION_PARTS,
    fleet_correlation,
    fleet_dispersion,
    vehicle_dispersion,
)
from models.trip_correlation import PartCorrelation, TripTrials
from models.trip_history import PartMoments

GAMMA = PARTS.index("gamma")


def moments_of(successes: np.ndarray, trials: np.ndarray) -> PartMoments:
    """The gamma part's moments of trips with these per-trip counts (the other parts empty)."""
    parts = np.zeros((successes.size, len(PARTS), 2), dtype=np.int64)
    parts[:, GAMMA, 0], parts[:, GAMMA, 1] = successes, trials
    return PartMoments.of_trips(parts)[GAMMA]


def trips(
    rng: np.random.Generator, sizes: np.ndarray, p: float, rho: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per-trip successes: binomial(n_t, p_t), p_t ~ Beta with mean p and intra-trip
    correlation rho (rho = 0: p_t = p)."""
    if rho == 0.0:
        return rng.binomial(sizes, p), sizes
    strength = 1.0 / rho - 1.0
    return rng.binomial(sizes, rng.beta(p * strength, (1 - p) * strength, sizes.size)), sizes


def test_for_trips_of_equal_size_it_is_pearsons_chi_square() -> None:
    rng = np.random.default_rng(1)
    sizes = np.full(12, 400)
    successes, _ = trips(rng, sizes, 0.3, 0.0)
    p = successes.sum() / sizes.sum()
    pearson = float(np.sum((successes - sizes * p) ** 2 / (sizes * p * (1 - p))))
    found = vehicle_dispersion(moments_of(successes, sizes))
    assert found is not None
    assert found.degrees_of_freedom == pytest.approx(11.0, rel=1e-12)
    assert found.statistic == pytest.approx(pearson, rel=1e-9)
    assert found.p_value == pytest.approx(float(stats.chi2.sf(pearson, 11)), rel=1e-9)


def test_without_dispersion_the_test_holds_its_level_and_with_it_has_power() -> None:
    """2,000 vehicles of 15 trips of 50 to 600 trials at p = 0.3: rejections at 5% are 5%
    within their binomial spread when the trips share p, and nearly all when trips differ
    with rho = 0.02."""
    rng = np.random.default_rng(2)
    rejected = {0.0: 0, 0.02: 0}
    for rho in rejected:
        for _ in range(2000):
            sizes = rng.integers(50, 601, size=15)
            found = vehicle_dispersion(moments_of(*trips(rng, sizes, 0.3, rho)))
            assert found is not None
            rejected[rho] += found.p_value < 0.05
    assert 0.04 * 2000 <= rejected[0.0] <= 0.06 * 2000
    assert rejected[0.02] >= 0.9 * 2000


def test_the_fleets_rho_recovers_the_simulated_one() -> None:
    rng = np.random.default_rng(3)
    for rho in (0.0, 0.005, 0.05):
        vehicles = []
        for _ in range(400):
            p = rng.uniform(0.1, 0.5)  # vehicles differ; each is tested about its own p^
            sizes = rng.integers(20, 400, size=int(rng.integers(3, 30)))
            vehicles.append(moments_of(*trips(rng, sizes, p, rho)))
        found = fleet_dispersion(vehicles)
        assert found is not None
        assert found.rho == pytest.approx(rho, abs=0.1 * rho + 0.0005)
        if rho == 0.0:
            assert found.p_value > 0.01
        else:
            assert found.p_value < 1e-6


def test_trips_that_say_nothing_of_dispersion_give_none() -> None:
    assert vehicle_dispersion(moments_of(np.array([30]), np.array([100]))) is None  # one trip
    assert vehicle_dispersion(moments_of(np.array([0, 0]), np.array([50, 80]))) is None
    assert vehicle_dispersion(moments_of(np.array([50, 80]), np.array([50, 80]))) is None
    assert fleet_dispersion([moments_of(np.array([3]), np.array([9]))]) is None


def test_effective_trials_is_the_design_effect_of_the_trips() -> None:
    equal = trip_trials_of(moments_of(np.array([10, 12, 9]), np.array([100, 100, 100])))
    assert PartCorrelation(0.0).effective_trials(300, equal) == 300
    assert PartCorrelation(0.01).effective_trials(300, equal) == pytest.approx(
        300 / (1 + 99 * 0.01)
    )
    assert PartCorrelation(1.0).effective_trials(300, equal) == pytest.approx(3.0)  # one draw
    sizes = np.array([10, 200, 40])
    mixed = trip_trials_of(moments_of(np.array([1, 50, 9]), sizes))
    rho = 0.03
    # Kish's design effect for unequal trips: 1 + (sum n^2 / sum n - 1) rho.
    expected = sizes.sum() / (1 + (float(np.sum(sizes**2)) / sizes.sum() - 1) * rho)
    assert PartCorrelation(rho).effective_trials(250, mixed) == pytest.approx(expected, rel=1e-12)


def trip_trials_of(moments: PartMoments) -> TripTrials:
    return TripTrials(moments.sum_n, moments.sum_n2)


def test_trials_without_trips_come_in_trips_of_the_fleets_size() -> None:
    part = PartCorrelation(rho=0.02, trials_per_trip=50.0)
    assert part.effective_trials(400) == pytest.approx(400 / (1 + 49 * 0.02))
    recorded = TripTrials(trials=100, squares=2 * 50**2)  # two trips of 50
    # 100 trials in the vehicle's two trips and 300 uploaded as counts: each its own factor.
    assert part.effective_trials(400, recorded) == pytest.approx(
        100 / (1 + 49 * 0.02) + 300 / (1 + 49 * 0.02)
    )
    k, n = part.effective_counts(40, 400, recorded)
    assert k / n == pytest.approx(0.1)  # the estimate is kept, its weight falls
    assert PartCorrelation().effective_counts(7, 30) == (7.0, 30.0)  # rho = 0: as they are


def test_a_fleet_prices_with_its_rho_only_where_its_pooled_test_rejects() -> None:
    rng = np.random.default_rng(11)
    sizes = np.full(8, 100)

    def fleet(rho: float) -> list[tuple[PartMoments, ...]]:
        vehicles = []
        for _ in range(60):
            k, n = trips(rng, sizes, 0.2, rho)
            parts = np.zeros((sizes.size, len(PARTS), 2), dtype=np.int64)
            parts[:, GAMMA, 0], parts[:, GAMMA, 1] = k, n
            vehicles.append(PartMoments.of_trips(parts))
        return vehicles

    assert fleet_correlation(fleet(0.0)) == {}
    found = fleet_correlation(fleet(0.05))
    assert set(found) == {"gamma"}
    assert found["gamma"].rho == pytest.approx(0.05, rel=0.35)
    assert found["gamma"].trials_per_trip == pytest.approx(100.0)


def chain_trip_moments(chain: RiskChain, trips: int, seed: int) -> tuple[PartMoments, ...]:
    """Each part's moments over `trips` trips of the chain, counted trip by trip."""
    simulated = simulate_trips(chain, trips, seed=seed)
    matrices = simulated.trip_matrices()
    return PartMoments.of_trips(trip_part_counts(matrices, chain.space.conflict_state))


def test_on_the_chains_own_trips_the_test_is_near_its_level() -> None:
    """Trips of the paper's chain share their parameters, but a trip's trials are not a fixed
    number: its length depends on its outcomes, which the binomial reference leaves out. Over
    100 vehicles of 30 trips the test still rejects at most 10% at 5% for every part, and
    the fleet's Q is within 15% of its mean without dispersion."""
    space = StateSpace.from_config()
    chain = RiskChain.from_parameters(space, alpha=0.05, beta=0.25, p0=0.9, p3=0.01)
    vehicles = [chain_trip_moments(chain, 30, seed) for seed in range(100)]
    for name in DISPERSION_PARTS:
        part = [moments[PARTS.index(name)] for moments in vehicles]
        found = [vehicle_dispersion(moments) for moments in part]
        p_values = [dispersion.p_value for dispersion in found if dispersion is not None]
        assert len(p_values) >= 95
        assert np.mean(np.array(p_values) < 0.05) <= 0.10, name
        fleet = fleet_dispersion(part)
        assert fleet is not None
        assert 0.85 <= fleet.ratio <= 1.15, (name, fleet)
