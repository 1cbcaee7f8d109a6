"""Time of h plus g (the exit analysis) beside a dense numpy solve of the same system.

    python -m benchmarks.bench_exit [--sizes 10 1000 100000] [--dense-limit 5000]

The dense reference factors I - Q once and solves for h and the trip length together (two
right-hand sides), then forms g by the same renewal identity; it is skipped where the matrix
would not fit comfortably in memory. Each figure is the median of repeated runs.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from functools import partial

import numpy as np

from models import RiskChain, StateSpace, exit_analysis


def median_time(run: Callable[[], object], *, budget_s: float = 1.0) -> float:
    run()
    timings: list[float] = []
    spent = 0.0
    while spent < budget_s or len(timings) < 5:
        start = time.perf_counter()
        run()
        elapsed = time.perf_counter() - start
        timings.append(elapsed)
        spent += elapsed
        if len(timings) >= 10_000:
            break
    return statistics.median(timings)


def chain_of_size(D: int) -> RiskChain:
    space = StateSpace(
        frame_period_s=0.001,
        detect_s=0.8 + 0.002 * D,
        deadline_s=0.8,
        n_intervals=D,
        conflict_state=max(1, D // 4),
    )
    return RiskChain.from_parameters(space, alpha=0.02, beta=0.34, p0=0.9, p3=0.01)


def dense_solve(chain: RiskChain) -> None:
    D = chain.space.n_intervals
    P = chain.transition_matrix()
    Q = P[: D + 1, : D + 1]
    rhs = np.column_stack((P[: D + 1, D + 1], np.ones(D + 1)))
    solution = np.linalg.solve(np.eye(D + 1) - Q, rhs)
    h, trip = solution[:, 0], solution[:, 1]
    g0 = (trip[0] + 1.0 - h[0]) / h[0] if h[0] > 0 else np.inf
    _ = trip + (1.0 - h) * (1.0 + g0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 1_000, 100_000])
    parser.add_argument("--dense-limit", type=int, default=5_000)
    args = parser.parse_args()
    print(f"{'D':>8} {'h + g (ms)':>12} {'dense (ms)':>12} {'speed-up':>9}")
    for D in args.sizes:
        chain = chain_of_size(D)
        ours = median_time(partial(exit_analysis, chain))
        if args.dense_limit >= D:
            dense = median_time(partial(dense_solve, chain), budget_s=2.0)
            print(f"{D:>8,} {ours * 1e3:>12.4f} {dense * 1e3:>12.3f} {dense / ours:>8.0f}x")
        else:
            print(f"{D:>8,} {ours * 1e3:>12.4f} {'(too big)':>12} {'':>9}")


if __name__ == "__main__":
    main()
