"""Transition counts and between-trip moments in their stored JSON form, and back."""

from __future__ import annotations

from typing import Any

import numpy as np

from models import PARTS, PartMoments, StateSpace, StateZeroObservations, TransitionCounts


def counts_to_json(counts: TransitionCounts) -> dict[str, Any]:
    """The stored form of transition counts (the space is stored beside them)."""
    state0 = counts.state0
    return {
        "matrix": counts.matrix.tolist(),
        "state0": {
            "density_keys": state0.density_keys.tolist(),
            "stays": state0.stays.tolist(),
            "moves": state0.moves.tolist(),
            "unknown_stays": state0.unknown_stays,
            "unknown_moves": state0.unknown_moves,
        },
        "n_trips": counts.n_trips,
        "n_frames": counts.n_frames,
    }


def counts_from_json(space: StateSpace, data: dict[str, Any]) -> TransitionCounts:
    """Stored transition counts."""
    state0 = data["state0"]
    return TransitionCounts(
        space=space,
        matrix=np.array(data["matrix"], dtype=np.int64),
        state0=StateZeroObservations(
            density_keys=np.array(state0["density_keys"], dtype=np.int64),
            stays=np.array(state0["stays"], dtype=np.int64),
            moves=np.array(state0["moves"], dtype=np.int64),
            unknown_stays=int(state0["unknown_stays"]),
            unknown_moves=int(state0["unknown_moves"]),
        ),
        n_trips=int(data["n_trips"]),
        n_frames=int(data["n_frames"]),
    )


def moments_to_json(parts: tuple[PartMoments, ...]) -> dict[str, list[int]]:
    """The stored form of a history's between-trip moments: per part of `PARTS`, its sums of
    k, n, k^2, k n, n^2 and n^3 (JSON integers are exact at any size)."""
    return {
        name: [part.sum_k, part.sum_n, part.sum_k2, part.sum_kn, part.sum_n2, part.sum_n3]
        for name, part in zip(PARTS, parts, strict=True)
    }


def moments_from_json(data: dict[str, list[int]]) -> tuple[PartMoments, ...]:
    """Stored between-trip moments, in `PARTS` order."""
    return tuple(PartMoments(*(int(value) for value in data[name])) for name in PARTS)
