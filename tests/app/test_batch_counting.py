"""The counting pass of a batch job: rows to trips, key codes, the budget of open trips."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.config import Settings
from app.services import batch_counting
from app.services.batch_counting import _dictionary_codes, _trip_rows
from app.services.job_queue import JobRun
from app.services.trip_store import TripStore
from models import Telemetry, TripCounter, count_trip
from tests.app.trips import SPACE


def naive_rows(
    vehicle_codes: np.ndarray, trip_codes: np.ndarray, vehicles: list[str], trips: list[str]
) -> tuple[list[int], dict[tuple[str, str], int]]:
    """Row by row: each new (vehicle, trip) gets the next index; -1 for a missing key."""
    index: dict[tuple[str, str], int] = {}
    rows = []
    for vehicle, trip in zip(vehicle_codes.tolist(), trip_codes.tolist(), strict=True):
        if vehicle < 0 or trip < 0:
            rows.append(-1)
            continue
        rows.append(index.setdefault((vehicles[vehicle], trips[trip]), len(index)))
    return rows, index


def check_trip_rows(vehicle_codes: np.ndarray, trip_codes: np.ndarray) -> None:
    vehicles = [f"v{i}" for i in range(int(vehicle_codes.max(initial=0)) + 1)]
    trips = [f"t{i}" for i in range(int(trip_codes.max(initial=0)) + 1)]
    asked: list[list[tuple[str, str]]] = []
    opened: dict[tuple[str, str], int] = {}

    def resolve(keys: list[tuple[str, str]], rows: list[int]) -> list[int]:
        asked.append(keys)
        # Each key comes with its first row.
        assert [(vehicles[vehicle_codes[row]], trips[trip_codes[row]]) for row in rows] == keys
        for row in rows:  # no earlier row has the key
            earlier = (vehicle_codes[:row] == vehicle_codes[row]) & (
                trip_codes[:row] == trip_codes[row]
            )
            assert not earlier.any()
        return [opened.setdefault(key, len(opened)) for key in keys]

    pairs = batch_counting._pair_codes(vehicle_codes, trip_codes)
    rows = _trip_rows(
        pairs, vehicle_codes, trip_codes, pa.array(vehicles), pa.array(trips), resolve
    )
    expected, keys = naive_rows(vehicle_codes, trip_codes, vehicles, trips)
    # One question for the chunk, with each distinct key once (none if every key is missing).
    assert len(asked) == (1 if keys else 0)
    assert sorted(key for question in asked for key in question) == sorted(keys)
    # Indices may be handed out in another order; the grouping must be the same.
    key_of = {index: key for key, index in keys.items()}
    assert rows.tolist() == [-1 if row < 0 else opened[key_of[row]] for row in expected]


def test_rows_in_runs_map_to_their_trips() -> None:
    lengths = [5000, 1, 7000, 300, 2500]
    vehicle_codes = np.repeat(np.array([0, 1, 0, 2, 1]), lengths)
    trip_codes = np.repeat(np.array([0, 1, 2, 3, 1]), lengths)  # the last run repeats a key
    check_trip_rows(vehicle_codes, trip_codes)


def test_interleaved_rows_and_missing_keys_map_to_their_trips() -> None:
    rng = np.random.default_rng(8)
    vehicle_codes = rng.integers(-1, 4, 2000)
    trip_codes = rng.integers(-1, 6, 2000)
    check_trip_rows(vehicle_codes, trip_codes)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(-1, 3), st.integers(-1, 3), st.integers(1, 40)),
        min_size=0,
        max_size=30,
    )
)
def test_any_mix_of_runs_maps_like_row_by_row(runs: list[tuple[int, int, int]]) -> None:
    vehicle_codes = np.array([v for v, _, n in runs for _ in range(n)], dtype=np.int64)
    trip_codes = np.array([t for _, t, n in runs for _ in range(n)], dtype=np.int64)
    check_trip_rows(vehicle_codes, trip_codes)


@pytest.mark.parametrize(
    "column",
    [
        pa.array(["a", None, "b", "a"]),
        pa.array(["a", None, "b", "a"]).dictionary_encode(),
        pa.array(["", "a", None, ""]).dictionary_encode(),
        pa.array([7, None, 8, 7]),
    ],
)
def test_dictionary_codes_of_any_key_column(column: pa.Array) -> None:
    """Codes decode to the column's values; a null or empty id is missing (-1)."""
    codes, values = _dictionary_codes(column)
    decoded = [None if code < 0 else values[code].as_py() for code in codes.tolist()]
    assert decoded == [None if v in (None, "") else str(v) for v in column.to_pylist()]


class _SpyCounter(TripCounter):
    """A TripCounter that remembers how many trips it held open and how many it resumed."""

    most_open = 0
    resumed = 0

    def add(self, *args: Any, **kwargs: Any) -> None:
        _SpyCounter.most_open = max(_SpyCounter.most_open, self.n_open)
        super().add(*args, **kwargs)

    def resume(self, records: Sequence[bytes]) -> np.ndarray:
        _SpyCounter.resumed += len(records)
        return super().resume(records)


@pytest.mark.parametrize("layout", ["time-sorted", "trip-sorted"])
def test_a_job_holds_its_budget_of_trips_and_counts_each_as_alone(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, layout: str
) -> None:
    """Twelve trips, their rows in turn (a fleet log sorted by time: every chunk has rows of
    all twelve) or one trip after another, with room for two open trips: chunks are counted
    in parts of at most two trips, the others wait in the scratch file, and every trip counts
    as if posted alone."""
    rng = np.random.default_rng(5)
    n_trips, n_frames = 12, 40
    ttc = rng.choice([np.nan, 3.0, 2.1, 1.9, 1.5, 0.9], size=(n_trips, n_frames))
    frames = [(trip, k) for k in range(n_frames) for trip in range(n_trips)]
    if layout == "trip-sorted":
        frames.sort()
    lines = ["vehicle_id,trip_id,t_s,ttc_s"]
    for trip, k in frames:
        value = "" if np.isnan(ttc[trip, k]) else repr(float(ttc[trip, k]))
        lines.append(f"v{trip % 3},t{trip},{k * SPACE.frame_period_s!r},{value}")
    path = tmp_path / "log.csv"
    path.write_text("\n".join(lines) + "\n")
    settings = Settings(batch_chunk_rows=50, batch_trip_memory_mb=0.01)
    cap = batch_counting.trips_in_memory(SPACE, settings)
    assert cap == 2
    monkeypatch.setattr(batch_counting, "TripCounter", _SpyCounter)
    _SpyCounter.most_open = _SpyCounter.resumed = 0
    run = JobRun()
    store = TripStore(tmp_path / "job.trips")
    for _ in batch_counting.count_file(path, "csv", False, False, SPACE, settings, run, store):
        pass
    # Never more than twice the budget open (of twelve), so trips left before the file's
    # end; in the time-sorted log they came back, many times.
    assert _SpyCounter.most_open <= 2 * cap
    assert (_SpyCounter.resumed > n_trips) == (layout == "time-sorted")
    assert run.progress["trips_seen"] == n_trips
    finisher = TripCounter(SPACE)
    suspended = list(store.suspended())
    assert len(suspended) == n_trips
    summaries = finisher.finish_many(finisher.resume([record for _, _, record in suspended]))
    t = np.arange(n_frames) * SPACE.frame_period_s
    for (vehicle_id, trip_id, _), summary in zip(suspended, summaries, strict=True):
        trip = int(trip_id[1:])
        assert vehicle_id == f"v{trip % 3}"
        alone = count_trip(Telemetry.from_columns(t, ttc_s=ttc[trip]), SPACE)
        assert summary.counts == alone.counts
    store.close()


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 6), max_size=80), st.integers(1, 4))
def test_a_chunk_is_cut_into_longest_ranges_of_at_most_cap_trips(
    codes: list[int], cap: int
) -> None:
    pairs = np.array(codes, dtype=np.int64)
    ranges = batch_counting._slices(pairs, cap)
    assert [begin for begin, _ in ranges] == [0] + [end for _, end in ranges[:-1]]
    assert ranges[-1][1] == len(codes)
    if len(set(codes)) <= cap:
        assert ranges == [(0, len(codes))]
    for begin, end in ranges:
        assert len(set(codes[begin:end])) <= cap
        if end < len(codes) and len(ranges) > 1:  # one more row would be one trip too many
            assert len(set(codes[begin : end + 1])) == cap + 1
