"""The seeded check fleets (models.check_fleets): reproducible, sized as asked, with each
vehicle's truth its exact h0."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import special

from models import RiskChain, exit_analysis, simulate_trips
from models.check_fleets import FLEET_LAWS, P0, check_fleet
from models.credibility import PARTS, PartCounts
from models.dispersion import fleet_correlation
from models.errors import InvalidParameterError


@pytest.mark.parametrize("law", FLEET_LAWS)
def test_a_fleet_is_reproducible_and_its_truth_exact(law: str) -> None:
    first = check_fleet(law, 2, thin=10, thick=4)  # type: ignore[arg-type]
    again = check_fleet(law, 2, thin=10, thick=4)  # type: ignore[arg-type]
    assert np.array_equal(first.h0, again.h0)
    pairs = zip(first.counts, again.counts, strict=True)
    assert all(np.array_equal(a.matrix, b.matrix) for a, b in pairs)
    assert first.thin.sum() == 10
    assert np.all(first.trips[~first.thin] >= 20)
    assert [c.n_trips for c in first.counts] == first.trips.tolist()
    space = first.counts[0].space
    chain = RiskChain.from_parameters(
        space, alpha=first.alpha[0], beta=first.beta[0], p0=P0, p3=first.p3[0]
    )
    assert first.h0[0] == exit_analysis(chain).h0


def test_an_unknown_law_is_refused() -> None:
    with pytest.raises(InvalidParameterError, match="law"):
        check_fleet("gaussian", 1, thin=1, thick=1)  # type: ignore[arg-type]


def test_each_vehicles_moments_are_its_trips_counts() -> None:
    fleet = check_fleet("uniform", 3, thin=6, thick=2)
    space = fleet.counts[0].space
    for counts, moments in zip(fleet.counts, fleet.moments, strict=True):
        totals = PartCounts.of(counts)
        for name, part in zip(PARTS, moments, strict=True):
            assert (part.sum_k, part.sum_n) == totals.part(name)
    simulated = simulate_trips(
        RiskChain.from_parameters(space, alpha=0.08, beta=0.3, p0=P0, p3=0.1), 5, seed=9
    )
    matrices = simulated.trip_matrices()
    assert matrices.shape[0] == 5
    assert np.array_equal(matrices.sum(axis=0), simulated.counts().matrix)


def test_a_drivers_truth_over_varying_trips_is_its_mean_h0_over_their_law() -> None:
    fleet = check_fleet("uniform", 4, thin=2, thick=1, trip_spread=0.3)
    space = fleet.counts[0].space
    rng = np.random.default_rng(0)
    z = rng.standard_normal(4000)
    alpha = special.expit(special.logit(fleet.alpha[0]) + 0.3 * z)
    drawn = [
        exit_analysis(
            RiskChain.from_parameters(
                space, alpha=float(a), beta=fleet.beta[0], p0=P0, p3=fleet.p3[0]
            )
        ).h0
        for a in alpha
    ]
    assert abs(fleet.h0[0] - np.mean(drawn)) < 4 * np.std(drawn) / np.sqrt(z.size)
    point = RiskChain.from_parameters(
        space, alpha=fleet.alpha[0], beta=fleet.beta[0], p0=P0, p3=fleet.p3[0]
    )
    assert fleet.h0[0] > exit_analysis(point).h0  # convexity
    assert [c.n_trips for c in fleet.counts] == fleet.trips.tolist()


def test_the_chains_own_trips_give_no_correlation_and_varying_trips_do() -> None:
    """What a fleet prior prices with (`fleet_correlation`): nothing on a fleet of the paper's
    chain (its figures unchanged), theta's rho on one whose trips' alphas vary."""
    assert fleet_correlation(check_fleet("uniform", 1, thin=150, thick=50).moments) == {}
    varying = check_fleet("uniform", 1, thin=150, thick=50, trip_spread=0.3)
    assert "theta" in fleet_correlation(varying.moments)
