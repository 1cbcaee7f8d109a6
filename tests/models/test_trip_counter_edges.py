"""TripCounter at its edges: chunks with and without densities, atomicity, freed indices."""

from __future__ import annotations

import contextlib
import random
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.typing import ArrayLike, NDArray

from models import InvalidTelemetryError, StateSpace, Telemetry, TripSummary, count_trip
from models.trip_counter import TripCounter

SPACE = StateSpace.from_config()
PERIOD = SPACE.frame_period_s
NAN = float("nan")
# TTC values that visit every state, contact and "not approaching" (NaN), state 0 most often.
TTC_VALUES = [NAN, NAN, NAN, 3.0, 2.3, 2.1, 1.9, 1.5, 1.1, 0.9, 0.5, 0.0]

Trip = tuple[NDArray[Any], NDArray[Any], NDArray[Any]]


def _telemetry(t: ArrayLike, ttc: ArrayLike) -> Telemetry:
    return Telemetry.from_columns(t, ttc_s=ttc)


def _alone(trip: Trip) -> TripSummary:
    t, ttc, density = trip
    return count_trip(_telemetry(t, ttc), SPACE, density_veh_per_km=density)


def _assert_same(got: TripSummary, want: TripSummary) -> None:
    assert got.counts == want.counts
    np.testing.assert_array_equal(got.state_frames, want.state_frames)
    assert (got.n_segments, got.n_truncated_segments, got.n_skipped_frames, got.min_ttc_s) == (
        want.n_segments,
        want.n_truncated_segments,
        want.n_skipped_frames,
        want.min_ttc_s,
    )


@st.composite
def _trips(draw: st.DrawFn) -> list[Trip]:
    result = []
    for _ in range(draw(st.integers(1, 4))):
        n = draw(st.integers(1, 30))
        steps = draw(st.lists(st.sampled_from([1.0, 1.0, 1.0, 2.0]), min_size=n, max_size=n))
        t = np.cumsum(np.array(steps) * PERIOD)
        ttc = np.array(draw(st.lists(st.sampled_from(TTC_VALUES), min_size=n, max_size=n)))
        density = np.array(
            draw(st.lists(st.sampled_from([NAN, 10.0, 25.5]), min_size=n, max_size=n))
        )
        result.append((t, ttc, density))
    return result


def interleave(data: list[Trip], rng: random.Random) -> list[tuple[int, int]]:
    """(trip, frame) rows in a random interleaving, each trip's frames in time order."""
    order = [i for i, (t, _, _) in enumerate(data) for _ in range(t.size)]
    rng.shuffle(order)
    position = [0] * len(data)
    rows = []
    for i in order:
        rows.append((i, position[i]))
        position[i] += 1
    return rows


def _columns(
    data: list[Trip], rows: list[tuple[int, int]]
) -> tuple[Telemetry, NDArray[np.float64]]:
    t = np.array([data[i][0][k] for i, k in rows], dtype=np.float64)
    ttc = np.array([data[i][1][k] for i, k in rows], dtype=np.float64)
    density = np.array([data[i][2][k] for i, k in rows], dtype=np.float64)
    return _telemetry(t, ttc), density


def _state(counter: TripCounter) -> list[object]:
    """Everything a chunk may change, as plain Python values."""
    arrays = [
        counter._carry,
        counter._last_t,
        counter._counts,
        counter._state_frames,
        counter._summary,
        counter._min_ttc,
        counter._n_frames,
        counter._last_key,
    ]
    return [a.tolist() for a in arrays] + [repr(o) for o in counter._observations]


def test_a_chunk_without_densities_does_not_inherit_the_previous_chunks_last_density() -> None:
    # Frame 1 (state 1, density 10) ends chunk 1; frames 2-3 (state 0) come without densities;
    # the observation 3 -> 4 starts at frame 3, whose density is unknown, yet it is keyed 10.
    t = np.arange(6) * PERIOD
    ttc = np.array([NAN, 2.3, NAN, NAN, NAN, NAN])
    density = np.array([10.0, 10.0, NAN, NAN, 30.0, 30.0])
    counter = TripCounter(SPACE)
    trip = counter.open()
    counter.add(_telemetry(t[:2], ttc[:2]), [trip] * 2, density_veh_per_km=density[:2])
    counter.add(_telemetry(t[2:4], ttc[2:4]), [trip] * 2)
    counter.add(_telemetry(t[4:], ttc[4:]), [trip] * 2, density_veh_per_km=density[4:])
    _assert_same(counter.finish(trip), _alone((t, ttc, density)))


def test_a_state0_frame_ending_a_chunk_keeps_its_density_when_the_next_chunk_has_none() -> None:
    # Frame 1 (state 0, density 10) ends chunk 1; its observation 1 -> 2 completes in chunk 2,
    # which has no densities: it must still be keyed 10, as count_trip keys it.
    t = np.arange(4) * PERIOD
    ttc = np.full(4, NAN)
    density = np.array([10.0, 10.0, NAN, NAN])
    counter = TripCounter(SPACE)
    trip = counter.open()
    counter.add(_telemetry(t[:2], ttc[:2]), [trip] * 2, density_veh_per_km=density[:2])
    counter.add(_telemetry(t[2:], ttc[2:]), [trip] * 2)
    _assert_same(counter.finish(trip), _alone((t, ttc, density)))


@given(_trips(), st.randoms(use_true_random=False), st.integers(1, 20), st.data())
def test_chunks_with_and_without_densities_count_as_each_trip_alone(
    data: list[Trip], rng: random.Random, chunk_rows: int, draw: st.DataObject
) -> None:
    # A chunk posted without densities is a chunk whose densities are all unknown.
    rows = interleave(data, rng)
    counter = TripCounter(SPACE, capacity=1)
    ids = [counter.open() for _ in data]
    expected = [(t, ttc, density.copy()) for t, ttc, density in data]
    for start in range(0, len(rows), chunk_rows):
        chunk = rows[start : start + chunk_rows]
        telemetry, density = _columns(data, chunk)
        if draw.draw(st.booleans()):
            counter.add(telemetry, [ids[i] for i, _ in chunk], density_veh_per_km=density)
        else:
            counter.add(telemetry, [ids[i] for i, _ in chunk])
            for i, k in chunk:
                expected[i][2][k] = NAN
    for i, trip in enumerate(expected):
        _assert_same(counter.finish(ids[i]), _alone(trip))


@given(_trips(), st.randoms(use_true_random=False), st.integers(1, 20), st.data())
def test_a_failed_chunk_changes_nothing_and_its_retry_counts_as_alone(
    data: list[Trip], rng: random.Random, chunk_rows: int, draw: st.DataObject
) -> None:
    rows = interleave(data, rng)
    counter = TripCounter(SPACE, capacity=1)
    ids = [counter.open() for _ in data]
    bad_trip = draw.draw(st.integers(0, len(data) - 1))
    kept = [True] * len(data)
    for start in range(0, len(rows), chunk_rows):
        chunk = [(i, k) for i, k in rows[start : start + chunk_rows] if kept[i]]
        telemetry, density = _columns(data, chunk)
        if kept[bad_trip] and any(i == bad_trip for i, _ in chunk) and draw.draw(st.booleans()):
            where = draw.draw(
                st.sampled_from([n for n, (i, _) in enumerate(chunk) if i == bad_trip])
            )
            ttc = np.array([data[i][1][k] for i, k in chunk])
            ttc[where] = -1.0
            before = _state(counter)
            with pytest.raises(InvalidTelemetryError):
                counter.add(
                    _telemetry(telemetry.t_s, ttc),
                    [ids[i] for i, _ in chunk],
                    density_veh_per_km=density,
                )
            assert _state(counter) == before
            kept[bad_trip] = False  # drop the bad trip's rows, now and later; retry the chunk
            chunk = [(i, k) for i, k in chunk if i != bad_trip]
            telemetry, density = _columns(data, chunk)
        counter.add(telemetry, [ids[i] for i, _ in chunk], density_veh_per_km=density)
    for i, trip in enumerate(data):
        if kept[i]:
            _assert_same(counter.finish(ids[i]), _alone(trip))


def test_finishing_a_trip_twice_does_not_hand_its_index_to_two_trips() -> None:
    counter = TripCounter(SPACE)
    trip = counter.open()
    counter.finish(trip)
    with contextlib.suppress(ValueError):
        counter.finish(trip)
    assert counter.open() != counter.open()


def test_rows_naming_a_finished_trip_are_refused() -> None:
    counter = TripCounter(SPACE)
    trip = counter.open()
    counter.open()
    counter.finish(trip)
    with pytest.raises(ValueError, match="trip_of_row"):
        counter.add(_telemetry(np.zeros(1), np.full(1, NAN)), [trip])


def test_a_refused_finish_leaves_the_trip_open_as_it_was() -> None:
    t = np.arange(3) * PERIOD
    ttc = np.full(3, NAN)
    counter = TripCounter(SPACE)
    trip = counter.open()
    counter.add(_telemetry(t[:2], ttc[:2]), [trip] * 2)
    with pytest.raises(ValueError, match="density"):
        counter.finish(trip, density_veh_per_km=-1.0)
    counter.add(_telemetry(t[2:], ttc[2:]), [trip])
    _assert_same(counter.finish(trip), _alone((t, ttc, np.full(3, NAN))))
