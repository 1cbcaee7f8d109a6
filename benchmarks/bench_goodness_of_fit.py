"""Time of the goodness-of-fit figures a profile refit and the fit route compute (docs/model.md,
section 13).

    python -m benchmarks.bench_goodness_of_fit [--budget 1.0] [--trips 10000]

Rows: `goodness_of_fit` of a thin vehicle (5 trips: the bootstrap path, 999 replicates) and of
a thick one (500 trips: the chi-square path), each with its `fit_alpha_beta` computed inside
and passed in (as the service, which has it already, does); and the drift test over `--trips`
trip matrices of the default space (11 x 11), given as a list (stacked inside) or as one
array. Each figure is the median of repeated runs, with the 95th percentile.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from benchmarks.timing import timings
from models import (
    RiskChain,
    StateSpace,
    classify_transitions,
    fit_alpha_beta,
    goodness_of_fit,
    homogeneity_test,
    simulate_trips,
    split_halves,
)

SPACE = StateSpace.from_config()
CHAIN = RiskChain.from_parameters(SPACE, alpha=0.1, beta=0.3, p3=0.05, p0=0.6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=float, default=1.0, help="seconds per row")
    parser.add_argument("--trips", type=int, default=10_000)
    args = parser.parse_args()

    thin = simulate_trips(CHAIN, 5, seed=1).counts()
    thick = simulate_trips(CHAIN, 500, seed=2).counts()
    thin_fit = fit_alpha_beta(classify_transitions(thin.matrix, SPACE.conflict_state))
    thick_fit = fit_alpha_beta(classify_transitions(thick.matrix, SPACE.conflict_state))
    print(
        f"thin: {goodness_of_fit(thin, seed=0).p_value_method}, "
        f"thick: {goodness_of_fit(thick, seed=0).p_value_method}"
    )

    rng = np.random.default_rng(3)
    n = SPACE.n_states
    stacked = rng.poisson(0.3, size=(args.trips, n, n)).astype(np.int64)
    stacked[:, 1:, n - 1] = 0  # trips end from state 0 only
    stacked[:, n - 2 :, :] = 0  # the crash and terminal states are never left
    as_list = list(stacked)

    def drift(trips: list[NDArray[np.int64]] | NDArray[np.int64]) -> Callable[[int], object]:
        def run(_: int) -> object:
            halves = split_halves(trips)
            return homogeneity_test(halves.older, halves.newer)

        return run

    rows: list[tuple[str, Callable[[int], object]]] = [
        ("thin, bootstrap (fit inside)", lambda i: goodness_of_fit(thin, seed=i)),
        ("thin, bootstrap (fit given)", lambda i: goodness_of_fit(thin, seed=i, fit=thin_fit)),
        ("thick, chi-square (fit inside)", lambda i: goodness_of_fit(thick, seed=i)),
        ("thick, chi-square (fit given)", lambda i: goodness_of_fit(thick, seed=i, fit=thick_fit)),
        (f"drift, {args.trips} trips as a list", drift(as_list)),
        (f"drift, {args.trips} trips as an array", drift(stacked)),
    ]
    print(f"{'goodness of fit, D = 8':<38} {'median (ms)':>12} {'p95 (ms)':>10}")
    for label, run in rows:
        median, p95 = timings(run, budget_s=args.budget)
        print(f"{label:<38} {median * 1e3:>12.2f} {p95 * 1e3:>10.2f}")


if __name__ == "__main__":
    main()
