"""Trips for service tests: states of a simulated chain written out as TTC telemetry."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from models import (
    Checkpoint,
    RiskChain,
    StateSpace,
    TripHalves,
    TripHistory,
    halves_at,
    older_half_threshold,
    simulate_trips,
)

SPACE = StateSpace.from_config()


def ttc_of_states(
    states: np.ndarray[Any, np.dtype[np.int64]], space: StateSpace = SPACE
) -> list[float | None]:
    """A TTC inside each state's interval (null for free driving, 0.1 s for the crash state)."""
    edges = space.ttc_edges_s
    values: list[float | None] = []
    for state in states:
        if state == 0:
            values.append(None)
        elif state == space.crash_state:
            values.append(0.1)
        else:
            values.append(float(0.5 * (edges[state - 1] + edges[state])))
    return values


def simulated_trips(
    n_trips: int,
    *,
    seed: int,
    alpha: float = 0.1,
    beta: float = 0.3,
    p0: float = 0.9,
    p3: float = 0.02,
) -> list[dict[str, Any]]:
    """Trip bodies (ttc_s source) whose frames follow the chain; the terminal state dropped."""
    chain = RiskChain.from_parameters(SPACE, alpha=alpha, beta=beta, p0=p0, p3=p3)
    simulated = simulate_trips(chain, n_trips, seed=seed)
    bodies = []
    for index in range(n_trips):
        states = simulated.trip(index)
        if states[-1] == SPACE.terminal_state:
            states = states[:-1]
        period = SPACE.frame_period_s
        bodies.append(
            {
                "trip_id": f"trip-{seed}-{index}",
                "frames": {
                    "t_s": [k * period for k in range(states.size)],
                    "ttc_s": ttc_of_states(states),
                },
            }
        )
    return bodies


def recorded_history(
    matrices: Sequence[np.ndarray[Any, np.dtype[np.int64]]], space: StateSpace = SPACE
) -> tuple[TripHistory, list[Checkpoint]]:
    """The history the service keeps of trips recorded in this order, and the checkpoints it
    keeps (those the older half has not passed), as the model makes them appending the trips
    one at a time (grouped otherwise, it makes the same: tests/models/test_trip_history.py)."""
    history = TripHistory.empty(space.n_states)
    kept: dict[int, Checkpoint] = {}
    for matrix in matrices:
        history, new = history.advance([matrix], space.conflict_state)
        kept.update((checkpoint.n_trips, checkpoint) for checkpoint in new)
    threshold = older_half_threshold(history.transitions)
    return history, [cp for _, cp in sorted(kept.items()) if cp.transitions >= threshold]


def drift_cut(history: TripHistory, checkpoints: list[Checkpoint]) -> TripHalves:
    """The halves the fit route's drift compares: cut at the first checkpoint that reaches
    half of the transitions out of rows 1..D."""
    threshold = older_half_threshold(history.transitions)
    older = next(cp for cp in checkpoints if cp.transitions >= threshold)
    return halves_at(older, Checkpoint(history.n_trips, history.transitions, history.counts))
