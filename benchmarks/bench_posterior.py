"""Time of one cold quote's posterior figures: E[X] with Var(X) and its error (the tensor
rule), plus the 4000-draw band, for the default state space (D = 8) and two traffic items.

    python -m benchmarks.bench_posterior [--budget 2.0] [--draws 4000]

Cold: every run prices another vehicle (its posterior Betas moved by the run's index), so
nothing computed for one run serves the next; the service caches per (profile version,
prior version, densities) on top of this. Rows: p0 from its Beta (no density model) or
from the logistic's normal, with and without an override of alpha, and the two halves of
the thin case alone. Each figure is the median of repeated runs, with the 95th percentile.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

from benchmarks.timing import timings
from models import BetaPrior, LogisticP0, PricingPosterior, StateSpace, VehiclePosterior

SPACE = StateSpace.from_config()
LOGISTIC = LogisticP0(
    intercept=2.5,
    slope_per_veh_per_km=-0.02,
    intercept_se=0.25,
    slope_se=0.006,
    intercept_slope_cov=-0.0012,
)


def thin_vehicle(run: int) -> VehiclePosterior:
    """Two trips under a fleet prior, moved a little by `run` so that no two runs agree."""
    shift = 1e-3 * (run % 997)
    return VehiclePosterior(
        gamma=BetaPrior(26.0 + shift, 74.0),
        theta=BetaPrior(18.0, 16.0 + shift),
        p3=BetaPrior(5.0 + shift, 330.0),
        p0=BetaPrior(340.0, 40.0 + shift),
        credibility={},
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=float, default=2.0, help="seconds per row")
    parser.add_argument("--draws", type=int, default=4000)
    args = parser.parse_args()

    def quote(*, logistic: bool, alpha: float | None = None) -> Callable[[int], object]:
        def run(index: int) -> object:
            model = PricingPosterior(
                SPACE,
                thin_vehicle(index),
                (0.6, 0.4),
                densities_veh_per_km=(15.0, 45.0) if logistic else None,
                p0_model=LOGISTIC if logistic else None,
                alpha=alpha,
            )
            return model.frequency(), model.band([7, index, 1, 1], n_draws=args.draws)

        return run

    def half(which: str) -> Callable[[int], object]:
        def run(index: int) -> object:
            model = PricingPosterior(SPACE, thin_vehicle(index), (0.6, 0.4))
            if which == "frequency":
                return model.frequency()
            return model.band([7, index, 1, 1], n_draws=args.draws)

        return run

    rows = [
        ("E[X] + band, p0 Beta", quote(logistic=False)),
        ("E[X] + band, p0 logistic", quote(logistic=True)),
        ("E[X] + band, alpha = 0.02", quote(logistic=False, alpha=0.02)),
        ("E[X] alone (p0 Beta)", half("frequency")),
        (f"band alone ({args.draws} draws)", half("band")),
    ]
    print(f"{'one cold quote, D = 8, two items':<34} {'median (ms)':>12} {'p95 (ms)':>10}")
    for label, run in rows:
        median, p95 = timings(run, budget_s=args.budget)
        print(f"{label:<34} {median * 1e3:>12.2f} {p95 * 1e3:>10.2f}")


if __name__ == "__main__":
    main()
