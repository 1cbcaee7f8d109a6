"""TripCounter: trips counted over chunks and interleaved rows equal trips counted alone."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.typing import NDArray

from models import InvalidTelemetryError, StateSpace, Telemetry, TripSummary, count_trip
from models.trip_counter import TripCounter
from tests.models.test_trip_counter_edges import interleave

SPACE = StateSpace.from_config()
PERIOD = SPACE.frame_period_s
# TTC values that visit every state, contact and "not approaching" (NaN).
TTC_VALUES = [np.nan, 3.0, 2.3, 2.1, 1.9, 1.7, 1.5, 1.3, 1.1, 0.9, 0.5, 0.0]


@st.composite
def trips(
    draw: st.DrawFn,
) -> list[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]:
    """A few trips: (t_s, ttc_s, density) each, with time gaps and missing densities."""
    result = []
    for _ in range(draw(st.integers(1, 5))):
        n = draw(st.integers(1, 40))
        steps = draw(st.lists(st.sampled_from([1.0, 1.0, 1.0, 2.0]), min_size=n, max_size=n))
        t = np.cumsum(np.array(steps) * PERIOD)
        ttc = np.array(draw(st.lists(st.sampled_from(TTC_VALUES), min_size=n, max_size=n)))
        density = np.array(
            draw(st.lists(st.sampled_from([np.nan, 10.0, 25.5]), min_size=n, max_size=n))
        )
        result.append((t, ttc, density))
    return result


def alone(
    t: NDArray[np.float64], ttc: NDArray[np.float64], density: NDArray[np.float64]
) -> TripSummary:
    return count_trip(Telemetry.from_columns(t, ttc_s=ttc), SPACE, density_veh_per_km=density)


def assert_same(got: TripSummary, want: TripSummary) -> None:
    assert got.counts == want.counts
    np.testing.assert_array_equal(got.state_frames, want.state_frames)
    assert (got.n_segments, got.n_truncated_segments, got.n_skipped_frames) == (
        want.n_segments,
        want.n_truncated_segments,
        want.n_skipped_frames,
    )
    assert got.min_ttc_s == want.min_ttc_s


@given(trips(), st.randoms(use_true_random=False), st.integers(1, 50))
def test_interleaved_rows_in_chunks_count_as_each_trip_alone(
    data: list[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]],
    random: object,
    chunk_rows: int,
) -> None:
    import random as random_module

    assert isinstance(random, random_module.Random)
    counter = TripCounter(SPACE, capacity=1)
    ids = [counter.open() for _ in data]
    rows = interleave(data, random)
    for start in range(0, len(rows), chunk_rows):
        chunk = rows[start : start + chunk_rows]
        t = np.array([data[i][0][k] for i, k in chunk])
        ttc = np.array([data[i][1][k] for i, k in chunk])
        density = np.array([data[i][2][k] for i, k in chunk])
        counter.add(
            Telemetry.from_columns(t, ttc_s=ttc),
            np.array([ids[i] for i, _ in chunk]),
            density_veh_per_km=density,
        )
    for i, (t, ttc, density) in enumerate(data):
        assert_same(counter.finish(ids[i]), alone(t, ttc, density))


def test_a_bad_row_leaves_every_trip_as_it_was() -> None:
    counter = TripCounter(SPACE)
    first, second = counter.open(), counter.open()
    t: NDArray[np.float64] = np.arange(6, dtype=np.float64) * PERIOD
    counter.add(
        Telemetry.from_columns(t[:3], ttc_s=[np.nan, 2.1, 1.9]), np.array([first, second, first])
    )
    bad = Telemetry.from_columns(t[3:], ttc_s=[1.7, -1.0, 2.3])
    with pytest.raises(InvalidTelemetryError) as raised:
        counter.add(bad, np.array([first, second, first]))
    assert (raised.value.field, raised.value.index) == ("ttc_s", 1)
    # Drop the bad trip's row and add the chunk again: as if the bad row had never come.
    counter.add(Telemetry.from_columns(t[[3, 5]], ttc_s=[1.7, 2.3]), np.array([first, first]))
    assert_same(
        counter.finish(first),
        alone(t[[0, 2, 3, 5]], np.array([np.nan, 1.9, 1.7, 2.3]), np.full(4, np.nan)),
    )
    assert_same(counter.finish(second), alone(t[[1]], np.array([2.1]), np.full(1, np.nan)))


def test_finished_trips_free_their_index_for_a_fresh_trip() -> None:
    counter = TripCounter(SPACE, capacity=1)
    trip = counter.open()
    counter.add(Telemetry.from_columns([0.0, PERIOD], ttc_s=[2.1, 1.9]), np.array([trip, trip]))
    counter.finish(trip)
    again = counter.open()
    assert again == trip
    counter.add(Telemetry.from_columns([0.0], ttc_s=[np.nan]), np.array([again]))
    assert_same(
        counter.finish(again, density_veh_per_km=12.0),
        count_trip(Telemetry.from_columns([0.0], ttc_s=[np.nan]), SPACE, density_veh_per_km=12.0),
    )


def test_rows_must_name_open_trips() -> None:
    counter = TripCounter(SPACE)
    counter.open()
    with pytest.raises(ValueError, match="trip_of_row"):
        counter.add(Telemetry.from_columns([0.0], ttc_s=[1.0]), np.array([3]))


@given(trips(), st.randoms(use_true_random=False), st.integers(1, 30), st.booleans())
def test_trips_suspended_between_chunks_and_resumed_count_as_each_trip_alone(
    data: list[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]],
    random: object,
    chunk_rows: int,
    elsewhere: bool,
) -> None:
    """After every chunk, a random choice of trips is suspended and resumed when its rows
    come: in the same counter, or (`elsewhere`) in whichever of two counters takes the next
    chunk; some chunks come with densities and some without."""
    import random as random_module

    assert isinstance(random, random_module.Random)
    counters = [TripCounter(SPACE, capacity=1), TripCounter(SPACE, capacity=1)]
    suspended: dict[int, bytes] = dict(
        enumerate(counters[0].suspend(counters[0].open_many(len(data))))
    )
    rows = interleave(data, random)
    index: dict[int, int] = {}
    seen = [density.copy() for _, _, density in data]  # the densities as the counter saw them
    counter = counters[0]
    for start in range(0, len(rows), chunk_rows):
        if elsewhere and random.random() < 0.5:  # every trip moves to the other counter
            suspended.update(zip(index, counter.suspend(list(index.values())), strict=True))
            index = {}
            counter = counters[1] if counter is counters[0] else counters[0]
        chunk = rows[start : start + chunk_rows]
        back = sorted({i for i, _ in chunk} & suspended.keys())
        for i, trip in zip(back, counter.resume([suspended.pop(i) for i in back]), strict=True):
            index[i] = int(trip)
        with_densities = random.random() < 0.7
        if not with_densities:  # the chunk's frames are counted without a density
            for i, k in chunk:
                seen[i][k] = np.nan
        counter.add(
            Telemetry.from_columns(
                np.array([data[i][0][k] for i, k in chunk]),
                ttc_s=np.array([data[i][1][k] for i, k in chunk]),
            ),
            np.array([index[i] for i, _ in chunk]),
            density_veh_per_km=(
                np.array([data[i][2][k] for i, k in chunk]) if with_densities else None
            ),
        )
        away = [i for i in index if random.random() < 0.5]
        records = counter.suspend([index.pop(i) for i in away])
        suspended.update(zip(away, records, strict=True))
        assert counter.n_open == len(index)
    for i, trip in zip(suspended, counter.resume(list(suspended.values())), strict=True):
        index[i] = int(trip)
    for i, (t, ttc, _) in enumerate(data):
        assert_same(counter.finish(index[i]), alone(t, ttc, seen[i]))


def test_suspending_frees_the_index_and_resuming_reopens_the_trip() -> None:
    counter = TripCounter(SPACE)
    trip = counter.open()
    counter.add(Telemetry.from_columns([0.0, PERIOD], ttc_s=[2.1, 1.9]), np.array([trip, trip]))
    (record,) = counter.suspend([trip])
    assert counter.n_open == 0
    with pytest.raises(ValueError, match="trip_of_row"):
        counter.add(Telemetry.from_columns([2 * PERIOD], ttc_s=[1.7]), np.array([trip]))
    (again,) = counter.resume([record])
    counter.add(Telemetry.from_columns([2 * PERIOD], ttc_s=[1.7]), np.array([again]))
    assert_same(
        counter.finish(int(again)),
        alone(
            np.arange(3, dtype=np.float64) * PERIOD, np.array([2.1, 1.9, 1.7]), np.full(3, np.nan)
        ),
    )


def test_suspend_refuses_trips_that_are_not_open() -> None:
    counter = TripCounter(SPACE)
    trip = counter.open()
    for bad in ([trip + 1], [-1], [trip, trip]):
        with pytest.raises(ValueError, match="trips"):
            counter.suspend(bad)
    counter.finish(trip)
    with pytest.raises(ValueError, match="trips"):
        counter.suspend([trip])


def test_a_trip_resumed_in_another_counter_is_rolled_back_with_a_bad_chunk() -> None:
    """The resumed trip's chunk stamp is from the counter it left; were it kept, a counter at
    the same chunk number would take the trip as saved already and half-count a failed chunk."""
    first = TripCounter(SPACE)
    trip = first.open()
    for k in range(3):
        first.add(Telemetry.from_columns([k * PERIOD], ttc_s=[2.1]), np.array([trip]))
    (record,) = first.suspend([trip])
    second = TripCounter(SPACE)
    other = second.open()
    for k in range(2):
        second.add(Telemetry.from_columns([k * PERIOD], ttc_s=[np.nan]), np.array([other]))
    (resumed,) = second.resume([record])
    with pytest.raises(InvalidTelemetryError):
        second.add(
            Telemetry.from_columns([3 * PERIOD, 4 * PERIOD], ttc_s=[1.9, -1.0]),
            np.array([resumed, resumed]),
        )
    second.add(Telemetry.from_columns([3 * PERIOD], ttc_s=[1.9]), np.array([resumed]))
    assert_same(
        second.finish(int(resumed)),
        alone(
            np.arange(4, dtype=np.float64) * PERIOD,
            np.array([2.1, 2.1, 2.1, 1.9]),
            np.full(4, np.nan),
        ),
    )


@given(trips(), st.sampled_from([None, 17.5]))
def test_finishing_many_at_once_counts_each_trip_as_alone(
    data: list[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]],
    density: float | None,
) -> None:
    """Half the trips come with per-frame densities, half without; the density given at the
    finish goes to the state-0 observations that have none."""
    counter = TripCounter(SPACE)
    ids = counter.open_many(len(data)).tolist()
    expected = []
    for trip, (t, ttc, per_frame) in zip(ids, data, strict=True):
        frames = per_frame if trip % 2 else None
        counter.add(
            Telemetry.from_columns(t, ttc_s=ttc), np.full(t.size, trip), density_veh_per_km=frames
        )
        given_density: float | NDArray[np.float64] | None = density
        if frames is not None:
            given_density = (
                frames if density is None else np.where(np.isnan(frames), density, frames)
            )
        expected.append(
            count_trip(
                Telemetry.from_columns(t, ttc_s=ttc), SPACE, density_veh_per_km=given_density
            )
        )
    order = ids[::-1]
    got = counter.finish_many(order, density_veh_per_km=density)
    for summary, trip in zip(got, order, strict=True):
        assert_same(summary, expected[trip])
    assert counter.n_open == 0
    assert sorted(counter.open_many(len(data)).tolist()) == list(range(len(data)))


def test_a_trip_counted_with_densities_resumed_in_a_fresh_counter_keeps_them() -> None:
    """The fresh counter has seen no densities; the trip had, so its next chunk's observations
    are still recorded by density (the first one's from the last frame of the other counter)."""
    t = np.arange(4, dtype=np.float64) * PERIOD
    ttc = np.array([np.nan, 1.9, np.nan, np.nan])
    density = np.array([10.0, np.nan, np.nan, 25.0])
    first = TripCounter(SPACE)
    trip = first.open()
    first.add(Telemetry.from_columns(t[:1], ttc_s=ttc[:1]), [trip], density_veh_per_km=density[:1])
    (record,) = first.suspend([trip])
    second = TripCounter(SPACE)
    (trip,) = second.resume([record])
    second.add(Telemetry.from_columns(t[1:3], ttc_s=ttc[1:3]), [trip, trip])  # no densities
    second.add(Telemetry.from_columns(t[3:], ttc_s=ttc[3:]), [trip], density_veh_per_km=density[3:])
    assert_same(second.finish(int(trip)), alone(t, ttc, density))
