"""Time of a calibration to claims (docs/model.md, section 11) over a synthetic fleet, and of each
of its parts.

    python -m benchmarks.bench_calibration [--rows 100000] [--vehicles 10000] [--repeat 3]

The fleet: vehicles with h0 lognormal around 2e-4 (log-sd 0.8), rows (periods) dealt to
vehicles evenly, 50 to 500 trips per row, claims ~ Poisson(0.6 x trips x h0) and a Gamma amount
(shape 2, mean 3000) per claim. The full calibration fits the proportional, elastic and baseline
models, cross-validates all three over 5 folds by vehicle (5 more elastic GLMs), validates by
10 groups with the Gini, and fits the severity; its target is under 20 s at 100,000 rows of
10,000 vehicles. The parts are timed on their own beside it. Each figure is the best of
`--repeat` runs (statsmodels is imported before the first).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from models import (
    calibrate,
    claims_validation,
    cross_validate,
    fit_baseline,
    fit_elastic,
    fit_proportional,
    fit_severity,
    split_claim_rows,
)

TARGET_S = 20.0


def best_of(repeat: int, run: Callable[[], object]) -> float:
    timings = []
    for _ in range(repeat):
        start = time.perf_counter()
        run()
        timings.append(time.perf_counter() - start)
    return min(timings)


def synthetic_claims(
    rows: int, vehicles: int, *, seed: int = 0
) -> tuple[
    NDArray[np.int64],
    NDArray[np.float64],
    NDArray[np.int64],
    NDArray[np.float64],
    NDArray[np.float64],
]:
    """(vehicle, trips, claims, h0, amounts) of the fleet described in the module docstring."""
    rng = np.random.default_rng(seed)
    h0_of_vehicle = np.exp(rng.normal(np.log(2e-4), 0.8, vehicles))
    vehicle = rng.permutation(np.arange(rows, dtype=np.int64) % vehicles)
    trips = rng.uniform(50.0, 500.0, rows)
    h0 = h0_of_vehicle[vehicle]
    claims = rng.poisson(0.6 * trips * h0)
    amounts = rng.gamma(2.0, 1500.0, int(claims.sum()))
    return vehicle, trips, claims, h0, amounts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=100_000)
    parser.add_argument("--vehicles", type=int, default=10_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()

    vehicle, trips, claims, h0, amounts = synthetic_claims(args.rows, args.vehicles)
    fit_elastic(trips[:1000], claims[:1000], h0[:1000])  # imports statsmodels
    expected = 0.6 * trips * h0
    parts: list[tuple[str, Callable[[], object]]] = [
        ("split_claim_rows", lambda: split_claim_rows(trips, claims, h0)),
        ("fit_proportional", lambda: fit_proportional(trips, claims, h0)),
        ("fit_baseline", lambda: fit_baseline(trips, claims)),
        ("fit_elastic (1 GLM)", lambda: fit_elastic(trips, claims, h0)),
        ("cross_validate (5 folds)", lambda: cross_validate(vehicle, trips, claims, h0)),
        ("claims_validation", lambda: claims_validation(vehicle, trips, claims, expected)),
        ("fit_severity", lambda: fit_severity(amounts)),
    ]
    print(
        f"rows: {args.rows:,} of {args.vehicles:,} vehicles; {int(claims.sum()):,} claims "
        f"with amounts"
    )
    for name, run in parts:
        print(f"  {name:<26} {best_of(args.repeat, run) * 1e3:9.1f} ms")
    total_s = best_of(
        args.repeat, lambda: calibrate(vehicle, trips, claims, h0, claim_amounts=amounts)
    )
    verdict = "within" if total_s < TARGET_S else "OVER"
    print(f"  {'calibrate (all of it)':<26} {total_s * 1e3:9.1f} ms", end="  ")
    print(f"({verdict} the {TARGET_S:.0f} s target)")
    calibration = calibrate(vehicle, trips, claims, h0, claim_amounts=amounts)
    proportional, elastic = calibration.proportional, calibration.elastic
    cv = calibration.cross_validation
    print(
        f"kappa {proportional.kappa:.4f} (true 0.6), b {elastic.b:.3f} +- {elastic.b_se:.3f} "
        f"(true 1), Gini {calibration.validation.gini:.3f}; cross-validated deviance "
        f"{cv.proportional:,.0f} proportional, {cv.elastic:,.0f} elastic, "
        f"{cv.baseline:,.0f} baseline"
    )


if __name__ == "__main__":
    main()
