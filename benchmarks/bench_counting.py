"""Frames per second from telemetry columns to transition counts, beside a plain read pass.

    python -m benchmarks.bench_counting [--frames 10000000] [--trips 1000] [--repeat 5]

The read pass sums each of the six columns once (what merely touching the data costs); the
counting pass validates every frame, computes TTC and the state, splits segments and counts
transitions, in one compiled pass. Both are timed in the same run; the best of `--repeat` runs
is reported for each.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

from benchmarks.synthetic import car_following_columns
from models import StateSpace, Telemetry, count_trips


def best_of(repeat: int, run: Callable[[], object]) -> float:
    timings = []
    for _ in range(repeat):
        start = time.perf_counter()
        run()
        timings.append(time.perf_counter() - start)
    return min(timings)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10_000_000)
    parser.add_argument("--trips", type=int, default=1_000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()

    columns, starts = car_following_columns(args.frames, args.trips)
    telemetry = Telemetry.from_columns(**columns)
    space = StateSpace.from_config()
    warm_up = Telemetry.from_columns(**{name: values[:100] for name, values in columns.items()})
    count_trips(warm_up, [0, 100], space)  # compiles the kernel (or loads it from the cache)

    def read_pass() -> None:
        for values in columns.values():
            values.sum()

    def counting_pass() -> None:
        count_trips(telemetry, starts, space)

    read_s = best_of(args.repeat, read_pass)
    count_s = best_of(args.repeat, counting_pass)
    summaries = count_trips(telemetry, starts, space)
    read_rate = args.frames / read_s
    count_rate = args.frames / count_s
    transitions = sum(s.counts.n_transitions for s in summaries)
    crashes = sum(s.n_crashes for s in summaries)
    print(
        f"frames: {args.frames:,} in {args.trips:,} trips; {transitions:,} transitions, "
        f"{crashes:,} crash events"
    )
    print(f"read pass (sum of 6 columns): {read_rate / 1e6:8.1f} M frames/s")
    print(
        f"telemetry -> counts:          {count_rate / 1e6:8.1f} M frames/s "
        f"({100 * count_rate / read_rate:.0f}% of the read pass; target >= 15%)"
    )


if __name__ == "__main__":
    main()
