"""The timing loop the model benchmarks share."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable


def timings(
    run: Callable[[int], object], *, budget_s: float, least: int = 20
) -> tuple[float, float]:
    """(median, 95th percentile) in seconds of run(i) for i = 1, 2, ..., repeated until the
    budget is spent and at least `least` times; run(0) first, untimed (a warm-up). The index
    lets a run price another case each time, so that no cache serves the next."""
    run(0)
    spent, index = 0.0, 1
    samples: list[float] = []
    while spent < budget_s or len(samples) < least:
        start = time.perf_counter()
        run(index)
        elapsed = time.perf_counter() - start
        samples.append(elapsed)
        spent += elapsed
        index += 1
    samples.sort()
    return statistics.median(samples), samples[int(0.95 * (len(samples) - 1))]
