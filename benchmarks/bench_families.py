"""Time of the per_state family's work for one vehicle (D = 8) and of its strength's
empirical-Bayes fit over a fleet.

    python -m benchmarks.bench_families [--budget 1.0] [--vehicles 10000]

Rows: compare_families, fit_per_state, shrink_per_state and one per_state exit solve of one
vehicle's counts (each alone and all four together), and fit_per_state_strength over
`--vehicles` vehicles (count matrices built from per-row binomial draws, rows around each
vehicle's rate). Each figure is the median of repeated runs, with the 95th percentile.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np

from benchmarks.timing import timings
from models import (
    PerStateEstimate,
    PerStateStrength,
    RiskChain,
    StateSpace,
    StrengthFit,
    TransitionCounts,
    compare_families,
    fit_per_state,
    fit_per_state_strength,
    per_state_exit,
    shrink_per_state,
    simulate_trips,
)

SPACE = StateSpace.from_config()
STRENGTH = PerStateStrength(
    gamma=StrengthFit(120.0, 0.0, 0, 0, capped=False),
    theta=StrengthFit(40.0, 0.0, 0, 0, capped=False),
)


def fleet_counts(vehicles: int, seed: int) -> list[TransitionCounts]:
    """Vehicles with rows 1..D drawn around each vehicle's rate, adjacent moves only."""
    rng = np.random.default_rng(seed)
    D, c = SPACE.n_intervals, SPACE.conflict_state
    fleet = []
    for _ in range(vehicles):
        gamma = rng.beta(30 * 0.4, 30 * 0.6, size=D)
        theta = rng.beta(10 * 0.3, 10 * 0.7, size=D)
        n = rng.integers(50, 400, size=D)
        k = rng.binomial(n, gamma)
        errors = rng.binomial(k, theta)
        matrix = np.zeros((D + 3, D + 3), dtype=np.int64)
        for i in range(1, D + 1):
            if i == c:
                matrix[i, i], matrix[i, i - 1], matrix[i, i + 1] = (
                    n[i - 1] - k[i - 1],
                    k[i - 1] // 2,
                    k[i - 1] - k[i - 1] // 2,
                )
                continue
            step = 1 if i < c else -1
            matrix[i, i + step] = n[i - 1] - k[i - 1]
            matrix[i, i] = k[i - 1] - errors[i - 1]
            matrix[i, i - step] = errors[i - 1]
        fleet.append(TransitionCounts.from_matrix(SPACE, matrix))
    return fleet


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=float, default=1.0, help="seconds per row")
    parser.add_argument("--vehicles", type=int, default=10_000)
    args = parser.parse_args()

    chain = RiskChain.from_parameters(SPACE, alpha=0.12, beta=0.38, p0=0.9, p3=0.02)
    counts = simulate_trips(chain, 50, seed=3).counts()
    p1, p2, p3 = chain.p1, chain.p2, chain.p3

    def shrink() -> PerStateEstimate:
        return shrink_per_state(counts, centre_gamma=0.5, centre_theta=0.24, strength=STRENGTH)

    estimate = shrink()

    def solve() -> object:
        return per_state_exit(SPACE, estimate.alpha, estimate.beta, p1, p2, p3)

    def all_four() -> object:
        compare_families(counts)
        fit_per_state(counts)
        shrunk = shrink_per_state(counts, centre_gamma=0.5, centre_theta=0.24, strength=STRENGTH)
        return per_state_exit(SPACE, shrunk.alpha, shrunk.beta, p1, p2, p3)

    rows: list[tuple[str, Callable[[int], object], int]] = [
        ("compare_families", lambda _: compare_families(counts), 20),
        ("fit_per_state", lambda _: fit_per_state(counts), 20),
        ("shrink_per_state", lambda _: shrink(), 20),
        ("per_state_exit", lambda _: solve(), 20),
        ("all four, one vehicle", lambda _: all_four(), 20),
    ]
    fleet = fleet_counts(args.vehicles, 7)
    rows.append(
        (
            f"fit_per_state_strength, {args.vehicles} vehicles",
            lambda _: fit_per_state_strength(fleet),
            5,
        )
    )
    print(f"D = {SPACE.n_intervals}, c = {SPACE.conflict_state}")
    for name, run, least in rows:
        median, p95 = timings(run, budget_s=args.budget, least=least)
        print(f"{name:42s} median {median * 1e3:9.3f} ms   p95 {p95 * 1e3:9.3f} ms")


if __name__ == "__main__":
    main()
