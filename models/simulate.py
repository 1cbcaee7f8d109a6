"""Monte Carlo simulation of the risk chain: trips of states from free driving.

A trip starts in state 0 and runs until it enters the crash state D+1 or the terminal state
T = D+2. The same seed gives the same trips. Used to check the exit solver and the fit against
simulation, and to make synthetic data. `simulate_trips` runs the paper's chain;
`simulate_band_trips` any birth-death chain on 0..D given by its bands (the `per_state`
family's, `models.families.per_state_bands`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from models._kernels import path_simulation
from models.chain import RiskChain
from models.counts import StateZeroObservations, TransitionCounts
from models.errors import InvalidParameterError
from models.states import StateSpace


@dataclass(frozen=True, slots=True)
class SimulatedTrips:
    """Simulated trips back to back: trip i is `states[offsets[i]:offsets[i+1]]`."""

    space: StateSpace
    """The state space the trips ran in."""
    states: NDArray[np.int64]
    offsets: NDArray[np.int64]
    chain: RiskChain | None = None
    """The paper chain simulated; None for trips of bands given directly."""

    @property
    def n_trips(self) -> int:
        """Number of trips."""
        return int(self.offsets.size - 1)

    def trip(self, index: int) -> NDArray[np.int64]:
        """The states of trip `index`, from 0 to its exit state."""
        return self.states[self.offsets[index] : self.offsets[index + 1]]

    @property
    def exit_states(self) -> NDArray[np.int64]:
        """The last state of each trip: D+1 (crash), D+2 (terminal) or a cut-off state."""
        return self.states[self.offsets[1:] - 1]

    @property
    def lengths(self) -> NDArray[np.int64]:
        """Steps of each trip (transitions, the exit included)."""
        return np.diff(self.offsets) - 1

    def _sources(self) -> NDArray[np.intp]:
        """The positions of the states that start a transition (all but each trip's last)."""
        pairs = np.ones(self.states.size, dtype=np.bool_)
        pairs[self.offsets[1:] - 1] = False
        return np.flatnonzero(pairs)

    def trip_matrices(self) -> NDArray[np.int64]:
        """Each trip's transition counts, n_trips x (D+3) x (D+3) (their sum is `counts`'s
        matrix)."""
        n = self.space.n_states
        sources = self._sources()
        trip_of = np.repeat(np.arange(self.n_trips), np.diff(self.offsets))[sources]
        flat = (trip_of * n + self.states[sources]) * n + self.states[sources + 1]
        counted = np.bincount(flat, minlength=self.n_trips * n * n)
        matrices: NDArray[np.int64] = counted.reshape(self.n_trips, n, n).astype(np.int64)
        return matrices

    def counts(self, *, density_veh_per_km: float | None = None) -> TransitionCounts:
        """The transition counts of all trips, state-0 observations at one density."""
        space = self.space
        n = space.n_states
        sources = self._sources()
        matrix = np.bincount(
            self.states[sources] * n + self.states[sources + 1], minlength=n * n
        ).reshape(n, n)
        crash = space.crash_state
        state0 = StateZeroObservations.at_density(
            int(matrix[0, 0]), int(matrix[0, 1 : crash + 1].sum()), density_veh_per_km
        )
        # T is where a trip ends, not a frame; the crash state is one (a frame in contact).
        ended = int(np.count_nonzero(self.exit_states == space.terminal_state))
        return TransitionCounts(
            space=space,
            matrix=matrix.astype(np.int64),
            state0=state0,
            n_trips=self.n_trips,
            n_frames=int(self.states.size) - ended,
        )


def simulate_trips(
    chain: RiskChain, n_trips: int, *, seed: int, max_steps: int = 10_000_000
) -> SimulatedTrips:
    """Simulate `n_trips` trips of `chain` from state 0, each cut after `max_steps` steps."""
    trips = simulate_band_trips(
        chain.space, chain.up, chain.down, n_trips, seed=seed, max_steps=max_steps
    )
    return SimulatedTrips(
        space=trips.space, states=trips.states, offsets=trips.offsets, chain=chain
    )


def simulate_band_trips(
    space: StateSpace,
    up: ArrayLike,
    down: ArrayLike,
    n_trips: int,
    *,
    seed: int,
    max_steps: int = 10_000_000,
) -> SimulatedTrips:
    """Simulate `n_trips` trips from state 0 of the birth-death chain on 0..D with bands `up`
    and `down` (as `models.exit.birth_death_exit_analysis` takes them: up[D] is the crash,
    down[0] the trip's end), each cut after `max_steps` steps. The bands are not checked
    beyond their shape: build them with `chain_bands` or `per_state_bands`."""
    if n_trips < 1:
        raise InvalidParameterError("n_trips", n_trips, "must be >= 1")
    if max_steps < 1:
        raise InvalidParameterError("max_steps", max_steps, "must be >= 1")
    if not 0 <= seed < 2**32:
        raise InvalidParameterError("seed", seed, "must lie in 0..2**32-1")
    up_arr = np.ascontiguousarray(up, dtype=np.float64)
    down_arr = np.ascontiguousarray(down, dtype=np.float64)
    shape = (space.n_intervals + 1,)
    if up_arr.shape != shape or down_arr.shape != shape:
        raise InvalidParameterError(
            "up", (up_arr.shape, down_arr.shape), f"up and down must both have shape {shape}"
        )
    offsets = np.empty(n_trips + 1, dtype=np.int64)
    capacity = max(1024, 64 * n_trips)
    while True:
        states = np.empty(capacity, dtype=np.int64)
        written = path_simulation.simulate_paths(
            up_arr, down_arr, n_trips, seed, max_steps, states, offsets
        )
        if written >= 0:
            return SimulatedTrips(space=space, states=states[:written], offsets=offsets)
        capacity *= 4
