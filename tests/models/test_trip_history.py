"""A vehicle's trip history in bounded space (docs/model.md, sections 10 and 13).

The contract, checked on random trip sequences appended in random groups, with the checkpoints
kept as the service keeps them (those `advance` hands out, those below the older-half
threshold dropped): the halves read at the first checkpoint with s >= H are `split_halves`'s
exactly when the exact cut K is a checkpoint (always while S <= 62); otherwise the older half
holds fewer than 2^e more transitions out of rows 1..D (e = max(bit_length(H) - 5, 0), so at
most (S + 1) / 32); at most 35 checkpoints are kept once H >= 32, 65 before. The totals and the
between-trip moments equal the sums over the trips (`PartCounts` of each trip alone), in exact
integers.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.typing import NDArray

from models import (
    PARTS,
    Checkpoint,
    PartCounts,
    PartMoments,
    StateSpace,
    TransitionCounts,
    TripHistory,
    grid_index,
    halves_at,
    older_half_threshold,
    split_halves,
    transitions_out_of_rows,
)
from models.errors import InvalidParameterError


def grid_values_up_to(limit: int) -> list[int]:
    """The grid, written out: every integer to 31, then m 2^e for m in 16..31, e >= 1."""
    values = set(range(1, 32))
    e = 1
    while 16 << e <= limit:
        values.update(m << e for m in range(16, 32))
        e += 1
    return sorted(v for v in values if v <= limit)


def test_the_grid_index_counts_the_grid_values_up_to_a_sum() -> None:
    grid = grid_values_up_to(5000)
    sums = np.arange(0, 5000)
    expected = np.searchsorted(grid, sums, side="right")
    assert np.array_equal(grid_index(sums), expected)


@given(st.integers(0, 2**62))
def test_the_grid_index_is_exact_to_2_62(value: int) -> None:
    e = max(value.bit_length() - 5, 0)
    assert int(grid_index(np.array([value]))[0]) == 16 * e + (value >> e)


def test_the_grid_index_is_exact_next_to_powers_of_two_above_2_53() -> None:
    # A float rounds these up to the power of two: the bit length must not follow it.
    for k in (54, 60, 62):
        below = 2**k - 1
        assert grid_index(np.array([below]))[0] == 16 * (k - 5) + (below >> (k - 5))
        assert grid_index(np.array([below + 1]))[0] == grid_index(np.array([below]))[0] + 1


@st.composite
def trip_sequences(draw: st.DrawFn) -> tuple[StateSpace, list[NDArray[np.int64]], list[int]]:
    """A state space, trips with valid counts (some with no transition out of rows 1..D, a
    few much larger than the rest) and the sizes of the groups they are appended in."""
    D = draw(st.integers(1, 4))
    c = draw(st.integers(1, D))
    space = StateSpace(
        frame_period_s=0.05,
        detect_s=1.0 + D * 0.2,
        deadline_s=1.0,
        n_intervals=D,
        conflict_state=c,
    )
    n = space.n_states
    # The cells come from a drawn seed (drawing each through hypothesis is ten times slower);
    # the scale of each trip is drawn, so that some trips have no transition out of rows
    # 1..D and a few are much larger than the rest.
    scales = draw(st.lists(st.sampled_from([0, 1, 3, 20, 400]), min_size=1, max_size=40))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    trips = []
    for high in scales:
        matrix = np.zeros((n, n), dtype=np.int64)
        matrix[1 : D + 1, : D + 2] = rng.integers(0, high, size=(D, D + 2), endpoint=True)
        matrix[0, [0, 1, n - 1]] = rng.integers(0, [30, 5, 2], endpoint=True)
        trips.append(matrix)
    n_trips = len(trips)
    groups = []
    left = n_trips
    while left:
        size = draw(st.integers(1, left))
        groups.append(size)
        left -= size
    return space, trips, groups


def appended(
    space: StateSpace, trips: Sequence[NDArray[np.int64]], groups: Sequence[int]
) -> tuple[TripHistory, dict[int, Checkpoint], int]:
    """The history after appending the trips in these groups, with its checkpoints kept and
    dropped as the service does; and the most checkpoints held after any group."""
    history = TripHistory.empty(space.n_states)
    kept: dict[int, Checkpoint] = {}
    most, start = 0, 0
    for size in groups:
        history, new = history.advance(trips[start : start + size], space.conflict_state)
        start += size
        for checkpoint in new:
            kept.setdefault(checkpoint.n_trips, checkpoint)
        threshold = older_half_threshold(history.transitions)
        kept = {n: cp for n, cp in kept.items() if cp.transitions >= threshold}
        most = max(most, len(kept))
        check_halves(history, kept, trips[:start])
    return history, kept, most


def latest(history: TripHistory) -> Checkpoint:
    """The checkpoint of all the history's trips."""
    return Checkpoint(history.n_trips, history.transitions, history.counts)


def check_halves(
    history: TripHistory, kept: dict[int, Checkpoint], trips: Sequence[NDArray[np.int64]]
) -> None:
    exact = split_halves(list(trips))
    S = history.transitions
    if S == 0:
        assert not kept
        return
    H = older_half_threshold(S)
    chosen = kept[min(n for n, cp in kept.items() if cp.transitions >= H)]
    halves = halves_at(chosen, latest(history))
    running = np.cumsum(transitions_out_of_rows(np.stack(trips)))
    K = exact.n_older_trips
    if K in kept:
        assert chosen.n_trips == K
        assert np.array_equal(halves.older, exact.older)
        assert np.array_equal(halves.newer, exact.newer)
        assert (halves.n_older_trips, halves.n_newer_trips) == (
            exact.n_older_trips,
            exact.n_newer_trips,
        )
    else:
        assert S > 62  # every cut is a checkpoint while H <= 31
        assert chosen.n_trips > K
        e = max(H.bit_length() - 5, 0)
        extra = int(running[chosen.n_trips - 1]) - int(running[K - 1])
        assert 0 <= extra < 2**e <= (S + 1) / 32
    # The checkpoint's counts are those of its first trips.
    assert np.array_equal(chosen.counts, np.sum(trips[: chosen.n_trips], axis=0))
    assert chosen.transitions == int(running[chosen.n_trips - 1])
    assert np.array_equal(halves.older + halves.newer, np.sum(trips, axis=0))


@given(trip_sequences())
def test_checkpoints_give_the_exact_halves_or_stay_within_the_bound(
    case: tuple[StateSpace, list[NDArray[np.int64]], list[int]],
) -> None:
    space, trips, groups = case
    history, kept, most = appended(space, trips, groups)
    assert history.n_trips == len(trips)
    assert np.array_equal(history.counts, np.sum(trips, axis=0))
    H = older_half_threshold(history.transitions)
    assert len(kept) <= (35 if H >= 32 else 65)
    assert most <= 65


@given(trip_sequences())
def test_the_grouping_does_not_change_what_is_kept(
    case: tuple[StateSpace, list[NDArray[np.int64]], list[int]],
) -> None:
    space, trips, groups = case
    grouped, kept, _ = appended(space, trips, groups)
    one_by_one, alone, _ = appended(space, trips, [1] * len(trips))
    assert sorted(kept) == sorted(alone)
    assert grouped.moments == one_by_one.moments
    assert grouped.transitions == one_by_one.transitions


def test_a_large_trip_past_the_cut_is_not_moved_into_the_older_half() -> None:
    space = StateSpace.from_config()
    n = space.n_states

    def trip(transitions: int) -> NDArray[np.int64]:
        matrix = np.zeros((n, n), dtype=np.int64)
        matrix[1, 1] = transitions
        return matrix

    # Running sums 100, 200, ..., 1000, then 1001 (the cut: H = 1001), 1003, then a trip of
    # 999: L(1024) (the trip before the big one, s = 1003) is kept, so the older half takes
    # the small trip after the cut but not the big one.
    trips = [trip(100)] * 10 + [trip(1), trip(2), trip(999)]
    history, kept, _ = appended(space, trips, [len(trips)])
    chosen = kept[min(k for k, cp in kept.items() if cp.transitions >= 1001)]
    assert (chosen.n_trips, chosen.transitions) == (12, 1003)
    assert split_halves(trips).n_older_trips == 11
    assert halves_at(chosen, latest(history)).n_newer_trips == 1


def test_a_long_history_splits_within_the_bound_with_few_checkpoints() -> None:
    rng = np.random.default_rng(7)
    space = StateSpace.from_config()
    n = space.n_states
    trips = []
    for _ in range(3000):
        matrix = np.zeros((n, n), dtype=np.int64)
        matrix[1 : space.n_intervals + 1, : n - 1] = rng.poisson(3.0, (n - 3, n - 1))
        matrix[0, 0] = rng.integers(50, 500)
        trips.append(matrix)
    groups = list(rng.integers(1, 200, size=40))
    groups.append(len(trips) - sum(groups))
    history, _, most = appended(space, trips, groups)
    assert history.transitions > 5 * 10**5
    assert most <= 35


@given(trip_sequences())
def test_the_moments_are_the_sums_over_the_trips(
    case: tuple[StateSpace, list[NDArray[np.int64]], list[int]],
) -> None:
    space, trips, _ = case
    history, _ = TripHistory.empty(space.n_states).advance(trips, space.conflict_state)
    of_trips = [PartCounts.of(TransitionCounts.from_matrix(space, m)) for m in trips]
    for index, name in enumerate(PARTS):
        pairs = [counts.part(name) for counts in of_trips]
        assert history.moments[index] == PartMoments(
            sum_k=sum(k for k, _ in pairs),
            sum_n=sum(n for _, n in pairs),
            sum_k2=sum(k * k for k, _ in pairs),
            sum_kn=sum(k * n for k, n in pairs),
            sum_n2=sum(n * n for _, n in pairs),
            sum_n3=sum(n**3 for _, n in pairs),
        )


def test_the_moments_are_exact_past_64_bits() -> None:
    space = StateSpace.from_config()
    n = space.n_states
    big = np.zeros((n, n), dtype=np.int64)
    big[1, 2] = 2**61  # an intended move, a success of nothing but a trial of gamma
    big[0, 0] = 2**60
    history, _ = TripHistory.empty(n).advance([big, big, big], space.conflict_state)
    gamma = history.moments[PARTS.index("gamma")]
    assert gamma.sum_n == 3 * 2**61
    assert gamma.sum_n2 == 3 * 2**122
    assert gamma.sum_n3 == 3 * 2**183
    assert gamma.sum_k == gamma.sum_kn == 0
    p0 = history.moments[PARTS.index("p0")]
    assert (p0.sum_k, p0.sum_k2, p0.sum_kn) == (3 * 2**60, 3 * 2**120, 3 * 2**120)


def test_a_trip_under_another_space_is_refused() -> None:
    with pytest.raises(InvalidParameterError, match="trip_matrices"):
        TripHistory.empty(11).advance([np.zeros((12, 12), dtype=np.int64)], 2)
