"""Tests of models/counts.py: counts add, and hold only what counting can produce (docs/model.md,
section 3)."""

from __future__ import annotations

import functools
import operator

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.typing import NDArray

from models.counting import count_trip
from models.counts import (
    DEFAULT_DENSITY_BIN_VEH_PER_KM,
    MAX_DENSITY_VEH_PER_KM,
    StateZeroObservations,
    TransitionCounts,
    density_key,
    per_frame_density_keys,
)
from models.errors import ConfigMismatchError, InvalidParameterError
from models.fitting import fit_p0
from models.states import StateSpace
from models.telemetry import Telemetry
from tests.models.test_counting import (
    BINARY_DELTA,
    CRASH,
    INF,
    NAN,
    TERMINAL,
    _binary_space,
    _ttc_trip,
    _ttc_trips,
    _TtcTrip,
)

# ---------------------------------------------------------------------------------------------
# Additivity
# ---------------------------------------------------------------------------------------------


@given(st.lists(_ttc_trips(max_frames=15), min_size=1, max_size=6))
def test_total_of_many_equals_adding_them_one_by_one(trips: list[_TtcTrip]) -> None:
    space = _binary_space()
    counts = [count_trip(t.telemetry(), space, density_veh_per_km=t.density).counts for t in trips]
    assert TransitionCounts.total(counts) == functools.reduce(operator.add, counts)
    assert StateZeroObservations.total([c.state0 for c in counts]) == functools.reduce(
        operator.add, [c.state0 for c in counts]
    )


def test_total_of_nothing_or_of_mixed_spaces_is_refused() -> None:
    space = _binary_space()
    with pytest.raises(InvalidParameterError):
        TransitionCounts.total([])
    other = StateSpace.from_config(n_intervals=space.n_intervals + 1)
    with pytest.raises(ConfigMismatchError):
        TransitionCounts.total([TransitionCounts.zeros(space), TransitionCounts.zeros(other)])


def test_state_zero_totals_are_exact_beyond_float_precision() -> None:
    big = 2**60 + 1  # not representable as a float64
    part = StateZeroObservations(
        density_keys=np.array([5]),
        stays=np.array([big]),
        moves=np.array([3]),
        unknown_stays=0,
        unknown_moves=0,
    )
    total = StateZeroObservations.total([part, part])
    assert int(total.stays[0]) == 2 * big


@given(st.lists(_ttc_trips(max_frames=15), min_size=3, max_size=3))
def test_addition_is_associative_and_commutative(trips: list[_TtcTrip]) -> None:
    space = _binary_space()
    a, b, c = (count_trip(t.telemetry(), space, density_veh_per_km=t.density).counts for t in trips)
    assert a + b == b + a
    assert (a + b) + c == a + (b + c)
    assert a + TransitionCounts.zeros(space) == a
    total = a + b + c
    np.testing.assert_array_equal(total.matrix, a.matrix + b.matrix + c.matrix)
    assert total.n_trips == 3
    assert (
        total.state0.total_stays
        == a.state0.total_stays + b.state0.total_stays + c.state0.total_stays
    )
    assert total.state0.total_moves == total.matrix[0, 1 : CRASH + 1].sum()
    # Observations merge by density: the stays at each key are the sum of the parts'.
    merged: dict[int, int] = {}
    for part in (a, b, c):
        for key, stays in zip(
            part.state0.density_keys.tolist(), part.state0.stays.tolist(), strict=True
        ):
            merged[key] = merged.get(key, 0) + stays
    assert total.state0.density_keys.tolist() == sorted(merged)
    assert total.state0.stays.tolist() == [merged[k] for k in sorted(merged)]


@pytest.mark.parametrize(
    "other",
    [
        {"n_intervals": 4},
        {"conflict_state": 3},
        {"frame_period_s": 0.1},
        {"detect_s": 2.6, "n_intervals": 9},
    ],
)
def test_adding_counts_under_another_space_is_rejected(other: dict[str, float]) -> None:
    space = _binary_space()
    mine = count_trip(_ttc_trip([3.0, 2.3, 3.0]), space).counts
    settings = {"frame_period_s": BINARY_DELTA, **other}
    theirs = TransitionCounts.zeros(StateSpace.from_config(**settings))  # type: ignore[arg-type]
    with pytest.raises(ConfigMismatchError):
        mine + theirs
    with pytest.raises(ConfigMismatchError):
        theirs + mine


def test_adding_something_else_is_a_type_error() -> None:
    counts = TransitionCounts.zeros(_binary_space())
    with pytest.raises(TypeError):
        counts + 1  # type: ignore[operator]


# ---------------------------------------------------------------------------------------------
# TransitionCounts.from_matrix
# ---------------------------------------------------------------------------------------------


def _possible_matrix() -> NDArray[np.int64]:
    matrix = np.zeros((11, 11), dtype=np.int64)
    matrix[0, 0], matrix[0, 1], matrix[0, TERMINAL] = 50, 7, 3
    matrix[1, 0], matrix[1, 2], matrix[2, CRASH], matrix[8, 8] = 4, 3, 1, 2
    return matrix


def test_from_matrix_keeps_counts_and_state_zero_observations() -> None:
    space = StateSpace.from_config()
    counts = TransitionCounts.from_matrix(
        space, _possible_matrix().tolist(), n_trips=3, density_veh_per_km=22.5
    )
    np.testing.assert_array_equal(counts.matrix, _possible_matrix())
    assert counts.n_trips == 3
    assert counts.n_crashes == 1
    assert counts.n_terminals == 3
    assert counts.n_transitions == 70
    assert counts.n_frames == 70  # transitions out of 0..D: every count here
    assert counts.state0.density_keys.tolist() == [2250]
    assert (counts.state0.stays.tolist(), counts.state0.moves.tolist()) == ([50], [7])
    floats = TransitionCounts.from_matrix(space, _possible_matrix().astype(np.float64))
    np.testing.assert_array_equal(floats.matrix, _possible_matrix())
    assert (floats.state0.unknown_stays, floats.state0.unknown_moves) == (50, 7)


@pytest.mark.parametrize(
    ("i", "j"),
    [
        (CRASH, 0),  # leaving the crash state
        (CRASH, CRASH),
        (CRASH, TERMINAL),
        (TERMINAL, 0),  # leaving the terminal state
        (TERMINAL, TERMINAL),
        (1, TERMINAL),  # a trip ends from state 0 only
        (8, TERMINAL),
    ],
)
def test_from_matrix_rejects_impossible_entries(i: int, j: int) -> None:
    matrix = _possible_matrix()
    matrix[i, j] = 2
    with pytest.raises(InvalidParameterError) as info:
        TransitionCounts.from_matrix(StateSpace.from_config(), matrix)
    assert info.value.field == f"transition_counts[{i}][{j}]"


def test_from_matrix_rejects_negative_counts() -> None:
    matrix = _possible_matrix()
    matrix[2, 3] = -1
    with pytest.raises(InvalidParameterError) as info:
        TransitionCounts.from_matrix(StateSpace.from_config(), matrix)
    assert info.value.field == "transition_counts[2][3]"


@pytest.mark.parametrize("bad", [1.5, NAN, INF])
def test_from_matrix_rejects_non_integer_counts_naming_the_entry(bad: float) -> None:
    matrix = _possible_matrix().astype(np.float64)
    matrix[2, 3] = bad
    with pytest.raises(InvalidParameterError) as info:
        TransitionCounts.from_matrix(StateSpace.from_config(), matrix)
    assert info.value.field == "transition_counts[2][3]"


@pytest.mark.parametrize("shape", [(10, 10), (11, 12), (12, 12)])
def test_from_matrix_rejects_wrong_shape(shape: tuple[int, int]) -> None:
    with pytest.raises(InvalidParameterError) as info:
        TransitionCounts.from_matrix(StateSpace.from_config(), np.zeros(shape, dtype=np.int64))
    assert info.value.field == "transition_counts"


def test_from_matrix_rejects_strings_and_negative_trips() -> None:
    with pytest.raises(InvalidParameterError) as info:
        TransitionCounts.from_matrix(StateSpace.from_config(), [["a"] * 11] * 11)
    assert info.value.field == "transition_counts"
    with pytest.raises(InvalidParameterError) as info:
        TransitionCounts.from_matrix(StateSpace.from_config(), _possible_matrix(), n_trips=-1)
    assert info.value.field == "n_trips"


def test_from_matrix_adds_to_counted_trips() -> None:
    space = _binary_space()
    counted = count_trip(_ttc_trip([3.0, 3.0, 2.3, 3.0]), space).counts
    uploaded = TransitionCounts.from_matrix(space, counted.matrix, n_trips=1)
    total = counted + uploaded
    np.testing.assert_array_equal(total.matrix, 2 * counted.matrix)
    assert total.state0.total_stays == 2 * counted.state0.total_stays


# ---------------------------------------------------------------------------------------------
# Densities binned to DEFAULT_DENSITY_BIN_VEH_PER_KM and capped at MAX_DENSITY_VEH_PER_KM
# ---------------------------------------------------------------------------------------------


def test_a_trip_of_distinct_densities_keeps_at_most_cap_over_bin_keys() -> None:
    # On the 0.01 veh/km grid a trip whose every frame had its own density kept a key per
    # frame: millions for a long one, and every later trip to the vehicle decoded them all.
    n = 20_001
    space = StateSpace.from_config()
    telemetry = Telemetry.from_columns(
        np.arange(n) * space.frame_period_s, ttc_s=np.full(n, np.nan)
    )
    densities = np.linspace(0.0, MAX_DENSITY_VEH_PER_KM, n)
    state0 = count_trip(telemetry, space, density_veh_per_km=densities).counts.state0
    bins = round(MAX_DENSITY_VEH_PER_KM / DEFAULT_DENSITY_BIN_VEH_PER_KM) + 1
    assert state0.density_keys.size == bins
    assert state0.total_stays + state0.total_moves == n - 1
    np.testing.assert_array_equal(
        state0.densities_veh_per_km, np.arange(bins) * DEFAULT_DENSITY_BIN_VEH_PER_KM
    )


@pytest.mark.parametrize("density", [MAX_DENSITY_VEH_PER_KM + 0.01, 1e6])
def test_a_density_above_the_cap_is_refused(density: float) -> None:
    with pytest.raises(InvalidParameterError) as raised:
        density_key(density)
    assert raised.value.field == "density_veh_per_km"


def test_the_p0_fit_on_binned_densities_matches_the_fit_on_exact_ones() -> None:
    # 200,000 state-0 observations at densities uniform on [10, 60] veh/km, logit p0 =
    # 2 - 0.03 k. Rounding k to the nearest 0.5 adds an error of variance 0.5^2 / 12 to a
    # spread of variance 50^2 / 12: it attenuates the slope by 1e-4 of itself, some 1% of the
    # slope's standard error here. Tolerance: 5% of each standard error.
    rng = np.random.default_rng(11)
    k = rng.uniform(10.0, 60.0, 200_000)
    stays = rng.random(k.size) < 1.0 / (1.0 + np.exp(-(2.0 - 0.03 * k)))

    def observations(bin_veh_per_km: float) -> StateZeroObservations:
        keys = per_frame_density_keys(k, k.size, bin_veh_per_km=bin_veh_per_km)
        assert keys is not None
        return StateZeroObservations.from_arrays(keys, stays)

    exact, binned = fit_p0(observations(0.01)), fit_p0(observations(0.5))
    assert observations(0.5).density_keys.size <= 101
    assert binned.slope_per_veh_per_km == pytest.approx(
        exact.slope_per_veh_per_km, abs=0.05 * exact.slope_se
    )
    assert binned.intercept == pytest.approx(exact.intercept, abs=0.05 * exact.intercept_se)
