"""Tests of models/counting.py: the compiled counting pass and the counts it yields (docs/model.md,
sections 1 and 3)."""

from __future__ import annotations

import functools
import itertools
import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.typing import NDArray

from models.counting import count_trip, count_trips
from models.counts import StateZeroObservations
from models.errors import InvalidParameterError, InvalidTelemetryError
from models.states import StateSpace
from models.telemetry import Telemetry, time_to_collision
from models.trip_counter import TripSummary

NAN = math.nan
INF = math.inf

#: A frame period that is exact in binary, so timestamps k * delta / 2 and the split threshold
#: 1.5 delta carry no rounding: a step of exactly 1.5 delta is then testable.
BINARY_DELTA = 0.125


def _binary_space(n_intervals: int = 8) -> StateSpace:
    return StateSpace.from_config(frame_period_s=BINARY_DELTA, n_intervals=n_intervals)


def _ttc_trip(ttc: Sequence[float], periods: Sequence[float] | None = None) -> Telemetry:
    """A ttc-source trip; `periods` are the timestamps in frame periods (default 0, 1, 2, ...)."""
    steps = range(len(ttc)) if periods is None else periods
    return Telemetry.from_columns([p * BINARY_DELTA for p in steps], ttc_s=list(ttc))


# ---------------------------------------------------------------------------------------------
# Reference counter, written from the rules of docs/model.md, section 3
# ---------------------------------------------------------------------------------------------


@dataclass
class _Reference:
    matrix: NDArray[np.int64]
    state_frames: NDArray[np.int64]
    n_segments: int = 0
    n_truncated: int = 0
    n_crashes: int = 0
    n_skipped: int = 0
    min_ttc_s: float = INF
    #: (frame index of a state-0 frame that starts a counted transition, whether it stays in 0)
    state0: list[tuple[int, bool]] = field(default_factory=list)


def _reference_count(
    states: Sequence[int], t_s: Sequence[float], ttc_s: Sequence[float], space: StateSpace
) -> _Reference:
    """Count one trip as docs/model.md, section 3 says, in plain Python.

    1. Split the frames into segments wherever a step exceeds 1.5 delta.
    2. Cut the chain into runs: a run starts at a segment's first frame, or (after a crash) at
       the next frame in state 0, and ends at a crash or at the end of its segment. A segment
       that opens in the crash state shows no crash: it waits for state 0 like after a crash.
    3. Each run contributes its consecutive pairs; a run that ends its segment in state 0 adds
       C[0, T], one that ends it in 1..D is truncated, one that ends in D+1 is a crash event.
    """
    D = space.n_intervals
    crash, terminal = D + 1, D + 2
    n = len(states)
    segments: list[list[int]] = [[0]]
    for k in range(1, n):
        if t_s[k] - t_s[k - 1] > 1.5 * space.frame_period_s:
            segments.append([k])
        else:
            segments[-1].append(k)
    runs: list[list[int]] = []
    skipped = 0
    waiting_for_zero = False
    for segment in segments:
        run: list[int] | None = None
        for k in segment:
            state = states[k]
            if run is None:
                if state == 0 or (state != crash and not waiting_for_zero):
                    run = [k]
                    runs.append(run)
                    waiting_for_zero = False
                else:
                    waiting_for_zero = True
                    skipped += 1
                continue
            run.append(k)
            if state == crash:
                run = None
                waiting_for_zero = True
    result = _Reference(
        matrix=np.zeros((D + 3, D + 3), dtype=np.int64),
        state_frames=np.bincount(np.asarray(states, dtype=np.int64), minlength=D + 2),
        n_segments=len(segments),
        n_skipped=skipped,
        min_ttc_s=min(ttc_s),
    )
    for run in runs:
        for a, b in itertools.pairwise(run):
            result.matrix[states[a], states[b]] += 1
            if states[a] == 0:
                result.state0.append((a, states[b] == 0))
        last = states[run[-1]]
        if last == crash:
            result.n_crashes += 1
        elif last == 0:
            result.matrix[0, terminal] += 1
        else:
            result.n_truncated += 1
    return result


def _expected_observations(
    state0: list[tuple[int, bool]], density: Sequence[float] | float | None
) -> tuple[dict[int, tuple[int, int]], int, int]:
    """Reference aggregation: {density key: (stays, moves)}, unknown stays, unknown moves."""
    table: dict[int, tuple[int, int]] = {}
    unknown_stays = unknown_moves = 0
    for frame, stays in state0:
        value = density if density is None or isinstance(density, float) else density[frame]
        if value is None or math.isnan(value):
            unknown_stays += stays
            unknown_moves += not stays
            continue
        key = 50 * round(value * 2)  # the default 0.5 veh/km bin, in units of 0.01 veh/km
        old_stays, old_moves = table.get(key, (0, 0))
        table[key] = (old_stays + stays, old_moves + (not stays))
    return table, unknown_stays, unknown_moves


def _assert_observations(
    observed: StateZeroObservations, expected: tuple[dict[int, tuple[int, int]], int, int]
) -> None:
    """Observed equals the reference table; a density with no observation at all is ignored."""
    table, unknown_stays, unknown_moves = expected
    keys = sorted(table)
    seen = (observed.stays + observed.moves) > 0
    assert np.all(np.diff(observed.density_keys) > 0), "keys sorted and distinct"
    assert observed.density_keys[seen].tolist() == keys
    assert observed.stays[seen].tolist() == [table[k][0] for k in keys]
    assert observed.moves[seen].tolist() == [table[k][1] for k in keys]
    assert (observed.unknown_stays, observed.unknown_moves) == (unknown_stays, unknown_moves)


def _assert_matches_reference(summary: TripSummary, reference: _Reference) -> None:
    np.testing.assert_array_equal(summary.counts.matrix, reference.matrix)
    np.testing.assert_array_equal(summary.state_frames, reference.state_frames)
    assert summary.n_segments == reference.n_segments
    assert summary.n_truncated_segments == reference.n_truncated
    assert summary.truncated == (reference.n_truncated > 0)
    assert summary.n_crashes == reference.n_crashes
    assert summary.n_skipped_frames == reference.n_skipped
    assert summary.min_ttc_s == reference.min_ttc_s


# ---------------------------------------------------------------------------------------------
# Hand-computed counting rules (binary space: delta = 0.125 s, D = 8, crash 9, T = 10)
# State of a TTC: >= 2.4 -> 0, [2.2, 2.4) -> 1, [2.0, 2.2) -> 2, ..., [0.8, 1.0) -> 8, < 0.8 -> 9.
# ---------------------------------------------------------------------------------------------

CRASH, TERMINAL = 9, 10


def _nonzero(summary: TripSummary) -> dict[tuple[int, int], int]:
    matrix = summary.counts.matrix
    return {(int(i), int(j)): int(matrix[i, j]) for i, j in np.argwhere(matrix)}


def test_transitions_between_consecutive_frames_and_terminal() -> None:
    summary = count_trip(_ttc_trip([NAN, 3.0, 2.3, 2.1, 3.0]), _binary_space())
    # States 0, 0, 1, 2, 0; the trip ends in 0.
    assert _nonzero(summary) == {(0, 0): 1, (0, 1): 1, (1, 2): 1, (2, 0): 1, (0, TERMINAL): 1}
    assert summary.state_frames.tolist() == [3, 1, 1, 0, 0, 0, 0, 0, 0, 0]
    assert (summary.n_segments, summary.n_truncated_segments, summary.n_crashes) == (1, 0, 0)
    assert not summary.truncated
    assert summary.min_ttc_s == 2.1
    assert summary.n_frames == 5
    assert summary.counts.n_trips == 1
    assert summary.counts.n_transitions == 5
    assert summary.counts.n_terminals == 1


def test_trip_ending_outside_state_zero_is_truncated() -> None:
    summary = count_trip(_ttc_trip([3.0, 2.3, 1.9]), _binary_space())
    assert _nonzero(summary) == {(0, 1): 1, (1, 3): 1}
    assert summary.truncated
    assert summary.n_truncated_segments == 1
    assert summary.counts.n_terminals == 0


def test_jumps_are_counted_as_they_are() -> None:
    summary = count_trip(_ttc_trip([3.0, 1.4, 3.0]), _binary_space())
    assert _nonzero(summary) == {(0, 5): 1, (5, 0): 1, (0, TERMINAL): 1}


def test_crash_is_one_event_and_counting_restarts_at_state_zero() -> None:
    # States 0, 1, 9, 9, 1, 0, 0: crash from 1; the second 9 and the 1 are skipped; the chain
    # restarts at frame 5 without a transition into it.
    summary = count_trip(_ttc_trip([3.0, 2.3, 0.5, 0.5, 2.3, 3.0, 3.0]), _binary_space())
    assert _nonzero(summary) == {(0, 1): 1, (1, CRASH): 1, (0, 0): 1, (0, TERMINAL): 1}
    assert summary.n_crashes == 1
    assert summary.n_skipped_frames == 2
    assert summary.state_frames.tolist() == [3, 2, 0, 0, 0, 0, 0, 0, 0, 2]
    assert summary.min_ttc_s == 0.5
    assert not summary.truncated


def test_trip_ending_in_the_crash_is_neither_terminal_nor_truncated() -> None:
    summary = count_trip(_ttc_trip([3.0, 0.0]), _binary_space())
    assert _nonzero(summary) == {(0, CRASH): 1}
    assert summary.n_crashes == 1
    assert not summary.truncated
    assert summary.counts.state0.total_moves == 1  # a crash from 0 is a move out of 0


def test_two_crashes_in_one_trip() -> None:
    summary = count_trip(_ttc_trip([2.3, 0.1, 3.0, 1.9, 0.7, 0.7, 3.0]), _binary_space())
    # 1 -> 9 | restart at 0 -> 3 -> 9 | restart at 0, end.
    assert _nonzero(summary) == {(1, CRASH): 1, (0, 3): 1, (3, CRASH): 1, (0, TERMINAL): 1}
    assert summary.n_crashes == 2
    assert summary.n_skipped_frames == 1


def test_time_gap_splits_segments_and_is_not_a_transition() -> None:
    # Frames at 0, 1, 2 | 5, 6 periods; states 0, 1, 0 | 1, 0. No 0 -> 1 across the gap.
    summary = count_trip(_ttc_trip([3.0, 2.3, 3.0, 2.3, 3.0], [0, 1, 2, 5, 6]), _binary_space())
    assert _nonzero(summary) == {(0, 1): 1, (1, 0): 2, (0, TERMINAL): 2}
    assert summary.n_segments == 2
    assert not summary.truncated


def test_segment_ending_in_one_to_d_is_truncated() -> None:
    summary = count_trip(_ttc_trip([3.0, 2.3, 3.0, 3.0], [0, 1, 4, 5]), _binary_space())
    assert _nonzero(summary) == {(0, 1): 1, (0, 0): 1, (0, TERMINAL): 1}
    assert (summary.n_segments, summary.n_truncated_segments) == (2, 1)
    assert summary.truncated


def test_step_of_exactly_one_and_a_half_periods_is_not_a_gap() -> None:
    # 1.5 * 0.125 = 0.1875 exactly; "a gap over 1.5 delta" splits, 1.5 delta itself does not.
    joined = count_trip(_ttc_trip([3.0, 3.0], [0.0, 1.5]), _binary_space())
    assert _nonzero(joined) == {(0, 0): 1, (0, TERMINAL): 1}
    assert joined.n_segments == 1
    just_over = float(np.nextafter(1.5 * BINARY_DELTA, INF))
    split = count_trip(Telemetry.from_columns([0.0, just_over], ttc_s=[3.0, 3.0]), _binary_space())
    assert _nonzero(split) == {(0, TERMINAL): 2}
    assert split.n_segments == 2


def test_skipping_after_a_crash_continues_across_a_gap() -> None:
    # Segment 1: 0 -> 9, then 8 skipped. Segment 2: 1 skipped, restart at 0, 0 -> 1, truncated.
    summary = count_trip(
        _ttc_trip([3.0, 0.5, 1.0, 2.3, 3.0, 2.3], [0, 1, 2, 10, 11, 12]), _binary_space()
    )
    assert _nonzero(summary) == {(0, CRASH): 1, (0, 1): 1}
    assert summary.n_skipped_frames == 2
    assert (summary.n_segments, summary.n_truncated_segments) == (2, 1)


def test_trip_opening_in_contact_is_skipped_without_a_crash_event() -> None:
    summary = count_trip(_ttc_trip([0.5, 0.5, 2.3, 3.0, 3.0]), _binary_space())
    assert _nonzero(summary) == {(0, 0): 1, (0, TERMINAL): 1}
    assert summary.n_crashes == 0
    assert summary.n_skipped_frames == 3


@pytest.mark.parametrize(
    ("ttc_s", "expected", "truncated"),
    [(3.0, {(0, TERMINAL): 1}, False), (1.9, {}, True), (0.2, {}, False)],
)
def test_single_frame_trip(
    ttc_s: float, expected: dict[tuple[int, int], int], truncated: bool
) -> None:
    summary = count_trip(_ttc_trip([ttc_s]), _binary_space())
    assert _nonzero(summary) == expected
    assert summary.truncated == truncated
    assert summary.n_crashes == 0


def test_contact_from_positions_is_a_crash() -> None:
    # gap = x_lead - x_follow - length: 30 (TTC 3 s), 8 (TTC 0.8 s, state 8), 0 (contact).
    telemetry = Telemetry.from_columns(
        [0.0, BINARY_DELTA, 2 * BINARY_DELTA],
        x_follow_m=[0.0, 12.0, 20.0],
        v_follow_mps=[10.0, 10.0, 10.0],
        x_lead_m=[35.0, 25.0, 25.0],
        v_lead_mps=[0.0, 0.0, 0.0],
        length_m=[5.0, 5.0, 5.0],
    )
    summary = count_trip(telemetry, _binary_space())
    assert _nonzero(summary) == {(0, 8): 1, (8, CRASH): 1}
    assert summary.min_ttc_s == 0.0


def test_counts_are_read_only_int64() -> None:
    summary = count_trip(_ttc_trip([3.0, 2.3]), _binary_space())
    assert summary.counts.matrix.dtype == np.int64
    assert summary.counts.matrix.shape == (11, 11)
    with pytest.raises(ValueError, match="read-only"):
        summary.counts.matrix[0, 0] = 5


# ---------------------------------------------------------------------------------------------
# Property: count_trip against the reference counter
# ---------------------------------------------------------------------------------------------

#: TTCs at and around every edge of the binary space, contact, NaN (not approaching), far.
_TTC_VALUES = [NAN, 10.0, 2.4, 2.39, 2.2, 2.1, 2.0, 1.8, 1.7, 1.4, 1.0, 0.8, 0.79, 0.3, 0.0]


@dataclass(frozen=True)
class _TtcTrip:
    ttc_s: list[float]
    t_s: list[float]
    density: list[float]

    def telemetry(self) -> Telemetry:
        return Telemetry.from_columns(self.t_s, ttc_s=self.ttc_s)


@st.composite
def _ttc_trips(draw: st.DrawFn, max_frames: int = 40) -> _TtcTrip:
    n = draw(st.integers(1, max_frames))
    ttc = draw(
        st.lists(
            st.one_of(st.sampled_from(_TTC_VALUES), st.floats(0.0, 3.0)), min_size=n, max_size=n
        )
    )
    # Steps in frame periods: mostly one, sometimes exactly the 1.5 limit, sometimes a gap.
    steps = draw(
        st.lists(st.sampled_from([1.0, 1.0, 1.0, 1.0, 0.5, 1.5, 2.0, 7.0]), min_size=n, max_size=n)
    )
    start = draw(st.integers(0, 1000)) * BINARY_DELTA
    t = [start + sum(steps[1 : k + 1]) * BINARY_DELTA for k in range(n)]
    density = draw(
        st.lists(
            st.sampled_from([NAN, 0.0, 0.57, 12.34, 12.341, 30.0, 45.5]), min_size=n, max_size=n
        )
    )
    return _TtcTrip(ttc_s=ttc, t_s=t, density=density)


def _reference_of(trip: _TtcTrip, space: StateSpace) -> _Reference:
    ttc = np.where(np.isnan(trip.ttc_s), INF, trip.ttc_s)  # NaN TTC: not approaching
    return _reference_count(space.state_of_ttc(ttc).tolist(), trip.t_s, ttc.tolist(), space)


@given(_ttc_trips(), st.sampled_from([8, 4, 2]))
def test_count_trip_matches_reference_counter(trip: _TtcTrip, n_intervals: int) -> None:
    space = _binary_space(n_intervals)
    reference = _reference_of(trip, space)
    summary = count_trip(trip.telemetry(), space)
    _assert_matches_reference(summary, reference)
    assert summary.n_frames == len(trip.ttc_s)
    _assert_observations(summary.counts.state0, _expected_observations(reference.state0, None))


@given(_ttc_trips(), st.sampled_from([None, 0.0, 25.0, 12.345, 0.57]))
def test_scalar_density_goes_to_state_zero_observations(
    trip: _TtcTrip, density: float | None
) -> None:
    space = _binary_space()
    reference = _reference_of(trip, space)
    summary = count_trip(trip.telemetry(), space, density_veh_per_km=density)
    _assert_matches_reference(summary, reference)
    _assert_observations(summary.counts.state0, _expected_observations(reference.state0, density))
    # Stays are C[0, 0], moves C[0, 1..D+1]: the terminal transition is not an observation.
    assert summary.counts.state0.total_stays == summary.counts.matrix[0, 0]
    assert summary.counts.state0.total_moves == summary.counts.matrix[0, 1 : CRASH + 1].sum()


@given(_ttc_trips())
def test_per_frame_density_goes_to_state_zero_observations(trip: _TtcTrip) -> None:
    space = _binary_space()
    reference = _reference_of(trip, space)
    summary = count_trip(trip.telemetry(), space, density_veh_per_km=trip.density)
    _assert_matches_reference(summary, reference)
    expected = _expected_observations(reference.state0, trip.density)
    _assert_observations(summary.counts.state0, expected)
    np.testing.assert_array_equal(
        summary.counts.state0.densities_veh_per_km, [k / 100 for k in sorted(expected[0])]
    )


@pytest.mark.parametrize(
    "ttc_s", [[3.0, 3.0, 2.3, 3.0], [1.9, 1.9], [3.0], [0.5, 3.0, 3.0]], ids=str
)
def test_scalar_density_equals_the_same_density_per_frame(ttc_s: list[float]) -> None:
    # The sufficient statistic must not depend on how the same density was passed (docs/model.md,
    # section 3).
    space = _binary_space()
    telemetry = _ttc_trip(ttc_s)
    per_trip = count_trip(telemetry, space, density_veh_per_km=20.0).counts
    per_frame = count_trip(telemetry, space, density_veh_per_km=[20.0] * len(ttc_s)).counts
    assert per_trip == per_frame


def test_per_frame_density_uses_the_density_of_the_state_zero_frame() -> None:
    # States 0, 0, 1, 0: observations at frame 0 (stay) and frame 1 (move); frame 3 ends the trip.
    summary = count_trip(
        _ttc_trip([3.0, 3.0, 2.3, 3.0]),
        _binary_space(),
        density_veh_per_km=[10.0, 20.0, 30.0, 40.0],
    )
    observed = summary.counts.state0
    assert observed.density_keys.tolist() == [1000, 2000]
    assert observed.stays.tolist() == [1, 0]
    assert observed.moves.tolist() == [0, 1]
    assert (observed.unknown_stays, observed.unknown_moves) == (0, 0)


# ---------------------------------------------------------------------------------------------
# Property: the compiled TTC and states agree with time_to_collision + state_of_ttc
# ---------------------------------------------------------------------------------------------

#: (gap, v_follow, v_lead) that land exactly on edges of the default space: 2.4, 2.0, 1.4, 0.8 s.
_EDGE_FRAMES = [(24.0, 10.0, 0.0), (28.0, 14.0, 0.0), (14.0, 10.0, 0.0), (8.0, 10.0, 0.0)]


#: Speeds to the micrometre per second: a closing speed is then 0 or >= ~1e-6 m/s. (Below
#: ~1e-306 m/s, gap / closing overflows; see test_telemetry's test_tiny_closing_speed.)
_SPEEDS = st.floats(0.0, 45.0).map(lambda v: round(v, 6))


@st.composite
def _car_frames(draw: st.DrawFn) -> dict[str, list[float]]:
    """Frames with positions and speeds: leaders absent, contact, receding, on edges."""
    n = draw(st.integers(1, 30))
    columns: dict[str, list[float]] = {
        name: [] for name in ("x_follow_m", "v_follow_mps", "x_lead_m", "v_lead_mps", "length_m")
    }
    columns["gap_m"] = []
    for _ in range(n):
        x_follow = draw(st.floats(-1000.0, 1000.0))
        if draw(st.integers(0, 5)) == 0:
            columns["x_follow_m"].append(x_follow)
            columns["v_follow_mps"].append(draw(_SPEEDS))
            columns["x_lead_m"].append(NAN)
            columns["v_lead_mps"].append(NAN)
            columns["length_m"].append(draw(st.sampled_from([NAN, 4.5])))
            columns["gap_m"].append(NAN)
            continue
        length = draw(st.floats(0.0, 12.0))
        if draw(st.integers(0, 4)) == 0:
            gap, v_follow, v_lead = draw(st.sampled_from(_EDGE_FRAMES))
        else:
            gap = draw(st.one_of(st.floats(-3.0, 80.0), st.just(0.0)))
            v_follow = draw(_SPEEDS)
            v_lead = draw(st.one_of(_SPEEDS, st.just(v_follow)))
        columns["x_follow_m"].append(x_follow)
        columns["v_follow_mps"].append(v_follow)
        columns["x_lead_m"].append(x_follow + length + gap)
        columns["v_lead_mps"].append(v_lead)
        columns["length_m"].append(length)
        columns["gap_m"].append(gap)
    return columns


def _assert_kernel_frames(telemetry: Telemetry, expected_ttc: NDArray[np.float64]) -> None:
    space = StateSpace.from_config()
    n = telemetry.n_frames
    expected_states = space.state_of_ttc(expected_ttc)
    # One-frame trips expose each frame: its TTC as min_ttc_s, its state in state_frames.
    frames = count_trips(telemetry, np.arange(n + 1), space)
    assert [f.min_ttc_s for f in frames] == expected_ttc.tolist()
    assert [int(np.argmax(f.state_frames)) for f in frames] == expected_states.tolist()
    assert all(int(f.state_frames.sum()) == 1 for f in frames)
    whole = count_trip(telemetry, space)
    assert whole.min_ttc_s == float(expected_ttc.min())
    np.testing.assert_array_equal(
        whole.state_frames, np.bincount(expected_states, minlength=space.n_intervals + 2)
    )


@given(_car_frames())
def test_kernel_ttc_matches_time_to_collision_positions(columns: dict[str, list[float]]) -> None:
    n = len(columns["gap_m"])
    positions = {k: v for k, v in columns.items() if k != "gap_m"}
    telemetry = Telemetry.from_columns(np.arange(n) / 15.0, **positions)
    expected = time_to_collision(**positions)
    _assert_kernel_frames(telemetry, expected)


@given(_car_frames())
def test_kernel_ttc_matches_time_to_collision_gap(columns: dict[str, list[float]]) -> None:
    n = len(columns["gap_m"])
    gaps = {k: columns[k] for k in ("gap_m", "v_follow_mps", "v_lead_mps")}
    telemetry = Telemetry.from_columns(np.arange(n) / 15.0, **gaps)
    expected = time_to_collision(**gaps)
    _assert_kernel_frames(telemetry, expected)


@given(
    st.lists(
        st.one_of(st.floats(0.0, 10.0), st.just(NAN), st.sampled_from([2.4, 1.4])),
        min_size=1,
        max_size=30,
    )
)
def test_kernel_ttc_matches_given_ttc(ttc: list[float]) -> None:
    telemetry = Telemetry.from_columns(np.arange(len(ttc)) / 15.0, ttc_s=ttc)
    expected = np.array([INF if math.isnan(v) else v for v in ttc])  # taken as is; NaN is +inf
    _assert_kernel_frames(telemetry, expected)


# ---------------------------------------------------------------------------------------------
# Validation (docs/model.md, section 1): every bad value names its field and frame
# ---------------------------------------------------------------------------------------------


def _valid_columns(source: str, n: int = 6) -> dict[str, list[float]]:
    t = [k / 15.0 for k in range(n)]
    if source == "ttc":
        return {"t_s": t, "ttc_s": [3.0, 2.0, NAN, 1.0, 0.5, 3.0][:n]}
    columns = {"t_s": t, "v_follow_mps": [20.0] * n, "v_lead_mps": [15.0] * n}
    if source == "gap":
        return {**columns, "gap_m": [40.0] * n}
    x_follow = [2.0 * k for k in range(n)]
    return {
        **columns,
        "x_follow_m": x_follow,
        "x_lead_m": [x + 40.0 for x in x_follow],
        "length_m": [4.5] * n,
    }


# (source, {column: value at frame 3}, field named by the error)
_BAD_FRAMES: list[tuple[str, dict[str, float], str]] = [
    *[
        (source, {"t_s": bad}, "t_s")
        for source in ("positions", "gap", "ttc")
        for bad in (NAN, INF, -INF, 2.0 / 15.0, 0.0)  # not finite; repeated; decreasing
    ],
    ("positions", {"x_follow_m": NAN}, "x_follow_m"),
    ("positions", {"x_follow_m": INF}, "x_follow_m"),
    ("positions", {"x_follow_m": -INF}, "x_follow_m"),
    ("positions", {"x_lead_m": INF}, "x_lead_m"),
    ("positions", {"x_lead_m": -INF}, "x_lead_m"),
    ("positions", {"length_m": NAN}, "length_m"),  # leader without a length
    ("positions", {"length_m": INF}, "length_m"),
    ("positions", {"length_m": -1.0}, "length_m"),
    ("positions", {"x_lead_m": NAN, "v_lead_mps": 15.0}, "v_lead_mps"),  # v_lead, no leader
    ("gap", {"gap_m": INF}, "gap_m"),
    ("gap", {"gap_m": -INF}, "gap_m"),
    ("gap", {"gap_m": NAN, "v_lead_mps": 15.0}, "v_lead_mps"),
    *[
        (source, {"v_follow_mps": bad}, "v_follow_mps")
        for source in ("positions", "gap")
        for bad in (NAN, INF, -INF, -0.1)
    ],
    *[
        (source, {"v_lead_mps": bad}, "v_lead_mps")  # leader without v_lead; bad v_lead
        for source in ("positions", "gap")
        for bad in (NAN, INF, -INF, -0.1)
    ],
    ("ttc", {"ttc_s": INF}, "ttc_s"),
    ("ttc", {"ttc_s": -INF}, "ttc_s"),
    ("ttc", {"ttc_s": -0.5}, "ttc_s"),
]


@pytest.mark.parametrize(("source", "bad", "field_name"), _BAD_FRAMES)
def test_bad_frame_names_field_and_index(
    source: str, bad: dict[str, float], field_name: str
) -> None:
    columns = _valid_columns(source)
    for name, value in bad.items():
        columns[name][3] = value
    telemetry = Telemetry.from_columns(**columns)
    with pytest.raises(InvalidTelemetryError) as info:
        count_trip(telemetry, StateSpace.from_config())
    assert info.value.field == field_name
    assert info.value.index == 3


@pytest.mark.parametrize("source", ["positions", "gap", "ttc"])
def test_valid_columns_are_accepted(source: str) -> None:
    telemetry = Telemetry.from_columns(**_valid_columns(source))
    assert count_trip(telemetry, StateSpace.from_config()).n_frames == 6


def test_edge_values_that_are_valid() -> None:
    # Zero speeds and length, no leader with a stray length: all valid (docs/model.md, section 1).
    telemetry = Telemetry.from_columns(
        [0.0, 0.1, 0.2],
        x_follow_m=[0.0, 0.0, 0.0],
        v_follow_mps=[0.0, 0.0, 5.0],
        x_lead_m=[10.0, NAN, 10.0],
        v_lead_mps=[0.0, NAN, 0.0],
        length_m=[0.0, 4.5, 0.0],
    )
    summary = count_trip(telemetry, StateSpace.from_config())
    assert summary.min_ttc_s == 2.0


def test_first_bad_frame_is_reported() -> None:
    columns = _valid_columns("positions")
    columns["v_follow_mps"][4] = -1.0
    columns["length_m"][2] = NAN
    with pytest.raises(InvalidTelemetryError) as info:
        count_trip(Telemetry.from_columns(**columns), StateSpace.from_config())
    assert (info.value.field, info.value.index) == ("length_m", 2)


def test_bad_frame_index_is_the_position_in_the_concatenated_telemetry() -> None:
    columns = _valid_columns("gap", 10)
    columns["t_s"] = [k / 15.0 for k in range(5)] * 2  # two trips, each restarting at 0
    columns["v_lead_mps"][7] = NAN
    telemetry = Telemetry.from_columns(**columns)
    with pytest.raises(InvalidTelemetryError) as info:
        count_trips(telemetry, [0, 5, 10], StateSpace.from_config())
    assert (info.value.field, info.value.index) == ("v_lead_mps", 7)


def test_timestamps_restarting_inside_one_trip_are_rejected() -> None:
    telemetry = Telemetry.from_columns([0.0, 0.1, 0.2, 0.0, 0.1], ttc_s=[3.0] * 5)
    with pytest.raises(InvalidTelemetryError) as info:
        count_trip(telemetry, StateSpace.from_config())
    assert (info.value.field, info.value.index) == ("t_s", 3)


@pytest.mark.parametrize("bad", [INF, -1.0])
def test_bad_per_frame_density(bad: float) -> None:
    density = [10.0, NAN, bad, 10.0]
    with pytest.raises(InvalidTelemetryError) as info:
        count_trip(_ttc_trip([3.0] * 4), _binary_space(), density_veh_per_km=density)
    assert (info.value.field, info.value.index) == ("density_veh_per_km", 2)


def test_per_frame_density_length_must_match() -> None:
    with pytest.raises(InvalidTelemetryError) as info:
        count_trip(_ttc_trip([3.0] * 4), _binary_space(), density_veh_per_km=[1.0, 2.0])
    assert info.value.field == "density_veh_per_km"


@pytest.mark.parametrize("bad", [NAN, INF, -5.0])
def test_bad_scalar_density(bad: float) -> None:
    with pytest.raises(InvalidParameterError) as info:
        count_trip(_ttc_trip([3.0] * 4), _binary_space(), density_veh_per_km=bad)
    assert info.value.field == "density_veh_per_km"


@pytest.mark.parametrize("starts", [[0, 3], [1, 4], [0, 2, 2, 4], [0, 3, 2, 4], [[0, 4]]])
def test_trip_starts_must_cover_the_frames(starts: list[int]) -> None:
    with pytest.raises(InvalidParameterError) as info:
        count_trips(_ttc_trip([3.0] * 4), starts, _binary_space())
    assert info.value.field == "trip_starts"


# ---------------------------------------------------------------------------------------------
# Additivity
# ---------------------------------------------------------------------------------------------


def _concatenate(trips: Sequence[_TtcTrip]) -> tuple[Telemetry, list[int]]:
    t = [v for trip in trips for v in trip.t_s]
    ttc = [v for trip in trips for v in trip.ttc_s]
    starts = [0]
    for trip in trips:
        starts.append(starts[-1] + len(trip.ttc_s))
    return Telemetry.from_columns(t, ttc_s=ttc), starts


@given(st.lists(_ttc_trips(max_frames=15), min_size=1, max_size=5), st.booleans())
def test_count_trips_equals_per_trip_counts(trips: list[_TtcTrip], per_frame: bool) -> None:
    space = _binary_space()
    telemetry, starts = _concatenate(trips)
    density: list[float] | float = (
        [v for trip in trips for v in trip.density] if per_frame else 20.0
    )
    together = count_trips(telemetry, starts, space, density_veh_per_km=density)
    assert len(together) == len(trips)
    for summary, trip in zip(together, trips, strict=True):
        alone = count_trip(
            trip.telemetry(), space, density_veh_per_km=trip.density if per_frame else 20.0
        )
        assert summary.counts == alone.counts
        np.testing.assert_array_equal(summary.state_frames, alone.state_frames)
        assert (summary.n_segments, summary.n_truncated_segments, summary.n_skipped_frames) == (
            alone.n_segments,
            alone.n_truncated_segments,
            alone.n_skipped_frames,
        )
        assert summary.min_ttc_s == alone.min_ttc_s
        reference = _reference_of(trip, space)
        _assert_matches_reference(summary, reference)
        _assert_observations(
            summary.counts.state0,
            _expected_observations(reference.state0, trip.density if per_frame else 20.0),
        )
    total = functools.reduce(operator.add, (s.counts for s in together))
    expected_total = np.sum([_reference_of(trip, space).matrix for trip in trips], axis=0)
    np.testing.assert_array_equal(total.matrix, expected_total)
    assert total.n_trips == len(trips)
    assert total.n_frames == telemetry.n_frames
