"""Monte Carlo trips of the risk chain.

References: the chain's own transition matrix (eq. 11) against empirical row frequencies, and a
pure-Python count of the simulated paths against `SimulatedTrips.counts`.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from numpy.typing import NDArray

from models import (
    RiskChain,
    SimulatedTrips,
    StateSpace,
    Telemetry,
    TransitionCounts,
    count_trips,
    simulate_trips,
)
from models.errors import InvalidParameterError

SPACE = StateSpace.from_config(n_intervals=5, conflict_state=3)  # sigma 0.32 s, c interior


def chain_of(space: StateSpace = SPACE, **overrides: float) -> RiskChain:
    parameters = {"alpha": 0.25, "beta": 0.25, "p0": 0.7, "p3": 0.1} | overrides
    return RiskChain.from_parameters(space, **parameters)


def direct_count(trips: SimulatedTrips) -> NDArray[np.int64]:
    """Transition counts of the trips, one pair of consecutive states at a time."""
    n = trips.space.n_states
    counts = [[0] * n for _ in range(n)]
    for index in range(trips.n_trips):
        path = [int(s) for s in trips.trip(index)]
        for here, there in itertools.pairwise(path):
            counts[here][there] += 1
    return np.array(counts, dtype=np.int64)


def test_same_seed_same_trips_other_seed_other_trips() -> None:
    chain = chain_of()
    first = simulate_trips(chain, 200, seed=7)
    again = simulate_trips(chain, 200, seed=7)
    other = simulate_trips(chain, 200, seed=8)
    np.testing.assert_array_equal(first.states, again.states)
    np.testing.assert_array_equal(first.offsets, again.offsets)
    assert not (
        first.states.size == other.states.size and np.array_equal(first.states, other.states)
    )


def test_trips_start_free_and_end_in_crash_or_terminal() -> None:
    chain = chain_of()
    trips = simulate_trips(chain, 1000, seed=11)
    D = SPACE.n_intervals
    crash, terminal = SPACE.crash_state, SPACE.terminal_state
    assert trips.n_trips == 1000
    assert trips.offsets[0] == 0
    assert trips.offsets[-1] == trips.states.size
    exits = set()
    for index in range(trips.n_trips):
        path = trips.trip(index)
        assert path[0] == 0
        assert path[-1] in (crash, terminal)
        assert np.all((path[:-1] >= 0) & (path[:-1] <= D)), index  # exits only at the end
        steps = np.diff(path)
        # Birth-death moves only, except 0 -> T.
        assert np.all((np.abs(steps) <= 1) | ((path[:-1] == 0) & (path[1:] == terminal)))
        assert trips.lengths[index] == path.size - 1
        exits.add(int(path[-1]))
    np.testing.assert_array_equal(trips.exit_states, trips.states[trips.offsets[1:] - 1])
    assert exits == {crash, terminal}  # both happen with these parameters


@pytest.mark.parametrize(
    "space",
    [SPACE, StateSpace.from_config(n_intervals=5, conflict_state=1), StateSpace.from_config()],
)
def test_row_frequencies_match_the_transition_matrix(space: StateSpace) -> None:
    chain = chain_of(space, alpha=0.3, beta=0.2)
    trips = simulate_trips(chain, 3000, seed=2024)
    counts = direct_count(trips)
    P = chain.transition_matrix()
    D = space.n_intervals
    tested = 0
    for i in range(D + 1):
        visits = int(counts[i].sum())
        if visits < 200:
            continue  # too few for the normal approximation below
        tested += 1
        frequency = counts[i] / visits
        # 5 binomial standard errors per cell: about 3 (D+1) cells, a false failure ~1e-5.
        tolerance = 5 * np.sqrt(P[i] * (1 - P[i]) / visits)
        assert np.all(np.abs(frequency - P[i]) <= tolerance), (i, frequency, P[i])
        # Impossible transitions never happen.
        assert np.all(counts[i][P[i] == 0.0] == 0), i
    assert tested >= min(D + 1, 7)  # the test must see most rows
    # The crash and terminal states are never left.
    assert counts[D + 1].sum() == 0
    assert counts[D + 2].sum() == 0


def test_counts_equal_a_direct_count() -> None:
    chain = chain_of()
    trips = simulate_trips(chain, 500, seed=3)
    direct = direct_count(trips)
    counts = trips.counts()
    np.testing.assert_array_equal(counts.matrix, direct)
    assert counts.space == SPACE
    assert counts.n_trips == 500
    assert counts.n_transitions == int(trips.lengths.sum())
    # Every trip ends once, at T or in a crash.
    assert counts.n_terminals + counts.n_crashes == 500
    state0 = counts.state0
    assert (state0.unknown_stays, state0.unknown_moves) == (direct[0, 0], direct[0, 1])
    assert state0.density_keys.size == 0

    at_density = trips.counts(density_veh_per_km=22.5)
    np.testing.assert_array_equal(at_density.matrix, direct)
    assert at_density.state0.densities_veh_per_km.tolist() == [22.5]
    assert at_density.state0.stays.tolist() == [direct[0, 0]]
    assert at_density.state0.moves.tolist() == [direct[0, 1]]
    assert at_density.state0.unknown_stays == at_density.state0.unknown_moves == 0


def telemetry_count(trips: SimulatedTrips) -> TransitionCounts:
    """Count the trips as telemetry would: one frame per state, T not being a frame.

    Each frame carries a TTC inside its state's interval (the interval midpoint; no leader
    in sight for state 0, a TTC below the deadline for the crash).
    """
    space = trips.space
    ttc_of_state = np.concatenate(([np.nan], -space.tta_values_s[1:]))
    paths = [trips.trip(i) for i in range(trips.n_trips)]
    frames = [path[path != space.terminal_state] for path in paths]
    starts = np.concatenate(([0], np.cumsum([f.size for f in frames])))
    states = np.concatenate(frames)
    telemetry = Telemetry.from_columns(
        np.arange(states.size) * space.frame_period_s, ttc_s=ttc_of_state[states]
    )
    summaries = count_trips(telemetry, starts, space)
    assert [s.n_segments for s in summaries] == [1] * trips.n_trips  # one segment per trip
    total = TransitionCounts.zeros(space)
    for summary in summaries:
        total = total + summary.counts
    return total


def test_counts_match_the_telemetry_count_of_the_same_trips() -> None:
    trips = simulate_trips(chain_of(), 200, seed=17)
    from_telemetry = telemetry_count(trips)
    counts = trips.counts()
    np.testing.assert_array_equal(counts.matrix, from_telemetry.matrix)
    assert counts.state0 == from_telemetry.state0
    assert counts.n_trips == from_telemetry.n_trips


def test_counts_report_the_frames_telemetry_would_have() -> None:
    # The terminal state T marks the end of a trip; it is not a frame. A trip 0, 0, 1, 0, T is
    # four frames, and counting it from telemetry gives n_frames = 4.
    trips = simulate_trips(chain_of(), 200, seed=17)
    ended = int(np.count_nonzero(trips.exit_states == SPACE.terminal_state))
    counts = trips.counts()
    assert counts.n_frames == trips.states.size - ended
    assert counts == telemetry_count(trips)


def test_long_trips_survive_the_buffer_regrowth() -> None:
    # alpha = 0.05 makes excursions from the conflict state long: about 1500 steps per trip,
    # more than the first buffer (1024 states) of a one-trip run holds; seed 42 gives 5860.
    chain = chain_of(alpha=0.05, beta=0.3, p3=0.01)
    alone = simulate_trips(chain, 1, seed=42)
    first_of_three = simulate_trips(chain, 3, seed=42)
    assert alone.states.size > 1024  # the regrowth path was taken
    np.testing.assert_array_equal(alone.trip(0), first_of_three.trip(0))
    assert alone.trip(0)[-1] in (SPACE.crash_state, SPACE.terminal_state)
    np.testing.assert_array_equal(alone.counts().matrix, direct_count(alone))


def test_trips_are_cut_after_max_steps() -> None:
    # alpha = 0 with 1 < c < D traps every trip that leaves state 0.
    trapped = chain_of(alpha=0.0, beta=0.3, p0=0.5, p3=0.2)
    trips = simulate_trips(trapped, 300, seed=5, max_steps=40)
    lengths = trips.lengths
    assert np.all(lengths <= 40)
    cut = trips.exit_states != SPACE.terminal_state
    # A trapped trip runs to the cut; one that ends at T never left state 0.
    assert np.all(lengths[cut] == 40)
    assert cut.any()
    assert not np.any(trips.exit_states == SPACE.crash_state)
    for index in np.flatnonzero(~cut):
        assert np.all(trips.trip(int(index))[:-1] == 0)
    np.testing.assert_array_equal(trips.counts().matrix, direct_count(trips))


def test_exit_shares_match_the_trip_end_probability() -> None:
    # A cheap consistency check: the share of trips ending at T estimates 1 - h(0).
    chain = chain_of(alpha=0.3, beta=0.2)
    D = SPACE.n_intervals
    P = chain.transition_matrix()
    Q = P[: D + 1, : D + 1]
    safe = np.linalg.solve(np.eye(D + 1) - Q, P[: D + 1, D + 2])[0]
    trips = simulate_trips(chain, 4000, seed=99)
    share = float(np.mean(trips.exit_states == SPACE.terminal_state))
    # 4.5 binomial standard errors: a false failure has probability ~7e-6.
    assert abs(share - safe) < 4.5 * math.sqrt(safe * (1 - safe) / 4000)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"n_trips": 0}, "n_trips"),
        ({"seed": -1}, "seed"),
        ({"seed": 2**32}, "seed"),
        ({"max_steps": 0}, "max_steps"),
    ],
)
def test_simulate_rejects_bad_arguments(kwargs: dict[str, int], field: str) -> None:
    arguments = {"n_trips": 10, "seed": 1, "max_steps": 100} | kwargs
    with pytest.raises(InvalidParameterError) as raised:
        simulate_trips(
            chain_of(),
            arguments["n_trips"],
            seed=arguments["seed"],
            max_steps=arguments["max_steps"],
        )
    assert raised.value.field == field
