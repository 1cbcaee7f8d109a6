"""A vehicle's trips in the order they were recorded, kept in bounded space (docs/model.md,
sections 10 and 13).

Trips are appended a group at a time (`TripHistory.advance`) and never changed. What is kept
of them, whatever their number:

* the totals: N trips, their summed (D+3) x (D+3) counts, and S = t_1 + ... + t_N with t_k
  the transitions out of rows 1..D of trip k (`transitions_out_of_rows`);
* the between-trip sums (`PartMoments`): for each part of credibility's factorised likelihood
  (`PARTS`: gamma, theta, p3, p0), with k_t and n_t its successes and trials in trip t
  (`trip_part_counts`), the sums of k, n, k^2, k n, n^2 and n^3 over the trips, exact
  integers: the moments a between-trip dispersion of the part is estimated from
  (docs/model.md, section 10);
* drift checkpoints (`Checkpoint`): the cumulative counts at a few trips, from which the drift
  test's halves are read (`halves_at`) instead of from every trip.

Checkpoints. The exact split (`split_halves`) takes the older half to trip K, the first whose
running sum s_k = t_1 + ... + t_k reaches H = ceil(S/2). The cumulative counts are kept at the
trips where s crosses a value of the grid

    G = {1, 2, ..., 31} and {m 2^e : 16 <= m <= 31, e >= 1}

(the integers of at most five significant bits: every integer to 31, then 16 values per
doubling): for each g in G both F(g), the first trip with s >= g, and L(g) = F(g) - 1, the last
with s < g. The older half is the first checkpoint with s >= H ("the nearest checkpoint at or
past the half point"). S only grows, so a checkpoint with s < H is never chosen again and is
dropped. Let g* be the smallest grid value >= H (g* <= S). Then, as tests/models/
test_trip_history.py checks on random trip sequences:

* if s_K >= g*, K = F(g*) is a checkpoint and the halves are exactly `split_halves`'s; so are
  they whenever H <= 31 (S <= 62), where every integer is a grid value;
* otherwise the checkpoint chosen is some c in (K, L(g*)], and H <= s_K <= s_c < g*: the older
  half holds s_c - s_K <= g* - 1 - H < 2^e more transitions out of rows 1..D than the exact
  one, with e = max(bit_length(H) - 5, 0), so 2^e <= H / 16 (fewer than (S + 1) / 32). The
  trips moved to it are those that carry them and any number of trips with none (which add
  nothing to the test's rows);
* at most 2 |G in [H, S]| + 1 checkpoints are kept: 35 once H >= 32 (G has at most 17 values
  in [H, 2H]), 65 before.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from models.counts import read_only
from models.credibility import PARTS, trip_part_counts
from models.errors import InvalidParameterError
from models.goodness_of_fit import TripHalves, older_half_threshold, transitions_out_of_rows

#: Significant bits of a grid value: 2^(GRID_BITS - 1) = 16 values per doubling.
GRID_BITS = 5


def _bit_length(values: NDArray[np.int64]) -> NDArray[np.int64]:
    """int.bit_length of each value >= 0, exactly: frexp's exponent is one too large only
    where a value above 2^53 rounds up to a power of two as a float."""
    _, exponent = np.frexp(values.astype(np.float64))
    exponent = exponent.astype(np.int64)
    too_large = (values >> np.maximum(exponent - 1, 0)) == 0
    length: NDArray[np.int64] = np.where(values == 0, 0, exponent - too_large)
    return length


def grid_index(running: ArrayLike) -> NDArray[np.int64]:
    """How many grid values are <= each running sum s >= 0: 16 e + (s >> e) with
    e = max(bit_length(s) - 5, 0). A trip crosses a grid value exactly where the index of its
    running sum exceeds that of the one before it."""
    values = np.asarray(running, dtype=np.int64)
    shift = np.maximum(_bit_length(values) - GRID_BITS, 0)
    index: NDArray[np.int64] = (shift << (GRID_BITS - 1)) + (values >> shift)
    return index


@dataclass(frozen=True, slots=True, eq=False)
class Checkpoint:
    """The cumulative counts of a vehicle's first `n_trips` trips."""

    n_trips: int
    """The trips it sums (the first ones recorded)."""
    transitions: int
    """s: their transitions out of rows 1..D."""
    counts: NDArray[np.int64]
    """Their summed (D+3) x (D+3) counts (read-only)."""


@dataclass(frozen=True, slots=True)
class PartMoments:
    """Sums over a vehicle's trips of one part's successes k_t and trials n_t per trip: what a
    moment estimator of the part's between-trip dispersion reads (docs/model.md, section 10).
    Python's exact integers: a cube of a count near 2^62 is far past 64 bits."""

    sum_k: int
    sum_n: int
    sum_k2: int
    sum_kn: int
    sum_n2: int
    sum_n3: int

    @staticmethod
    def of_trips(parts: NDArray[np.int64]) -> tuple[PartMoments, ...]:
        """The moments of each part over trips, from their `trip_part_counts` (m x 4 x 2), in
        `PARTS` order: in int64 where nothing can overflow there (m max^3 < 2^63), else in
        Python integers."""
        largest = int(parts.max(initial=0))
        exact = parts.astype(object) if largest**3 * parts.shape[0] >= 2**63 else parts
        k, n = exact[..., 0], exact[..., 1]
        totals = np.stack([k, n, k * k, k * n, n * n, n * n * n]).sum(axis=1)  # 6 x 4
        return tuple(PartMoments(*(int(total) for total in part)) for part in totals.T.tolist())

    def __add__(self, other: PartMoments) -> PartMoments:
        return PartMoments(
            self.sum_k + other.sum_k,
            self.sum_n + other.sum_n,
            self.sum_k2 + other.sum_k2,
            self.sum_kn + other.sum_kn,
            self.sum_n2 + other.sum_n2,
            self.sum_n3 + other.sum_n3,
        )


_NO_MOMENTS = tuple(PartMoments(0, 0, 0, 0, 0, 0) for _ in PARTS)


@dataclass(frozen=True, slots=True, eq=False)
class TripHistory:
    """What a vehicle keeps of its trips: their totals and between-trip moments; the
    checkpoints are kept beside it, as `advance` hands them out."""

    n_trips: int
    """N, the trips recorded."""
    transitions: int
    """S, their transitions out of rows 1..D."""
    counts: NDArray[np.int64]
    """Their summed (D+3) x (D+3) counts (read-only)."""
    moments: tuple[PartMoments, ...]
    """The between-trip moments of each of `PARTS`, in that order."""

    @classmethod
    def empty(cls, n_states: int) -> TripHistory:
        """No trips, under a state space of `n_states` (D + 3) states."""
        return cls(
            n_trips=0,
            transitions=0,
            counts=read_only(np.zeros((n_states, n_states), dtype=np.int64)),
            moments=_NO_MOMENTS,
        )

    def advance(
        self, trip_matrices: Sequence[ArrayLike] | NDArray[np.int64], conflict_state: int
    ) -> tuple[TripHistory, list[Checkpoint]]:
        """The history with these trips appended (their (D+3) x (D+3) counts in recorded
        order, the conflict state c of their space), and the checkpoints to keep among them and
        the trip before them: those at or above the new `older_half_threshold`. Kept
        checkpoints below it are no longer needed."""
        stack = np.asarray(trip_matrices, dtype=np.int64)
        if stack.shape[0] == 0:
            return self, []
        if stack.shape[1:] != self.counts.shape:
            raise InvalidParameterError(
                "trip_matrices",
                stack.shape,
                f"must be m x {self.counts.shape[0]} x "
                f"{self.counts.shape[0]}: the history's state space",
            )
        running = self.transitions + np.cumsum(transitions_out_of_rows(stack))
        index = grid_index(np.concatenate(([self.transitions], running)))
        crossing = np.flatnonzero(index[1:] > index[:-1])
        total = int(running[-1])
        threshold = older_half_threshold(total)
        # Positions in the group: k crossed a grid value, so k (F) and k - 1 (L) are kept;
        # -1 is the last trip before the group (none if there is none).
        positions = sorted(
            {int(k) for k in crossing} | {int(k) - 1 for k in crossing if k > 0 or self.n_trips}
        )
        kept = [p for p in positions if (running[p] if p >= 0 else self.transitions) >= threshold]
        checkpoints = []
        cumulative, summed_to = self.counts, 0
        for position in kept:
            end = position + 1
            cumulative = cumulative + stack[summed_to:end].sum(axis=0, dtype=np.int64)
            summed_to = end
            checkpoints.append(
                Checkpoint(
                    n_trips=self.n_trips + end,
                    transitions=int(running[position]) if position >= 0 else self.transitions,
                    counts=read_only(cumulative),
                )
            )
        advanced = TripHistory(
            n_trips=self.n_trips + stack.shape[0],
            transitions=total,
            counts=read_only(self.counts + stack.sum(axis=0, dtype=np.int64)),
            moments=tuple(
                mine + theirs
                for mine, theirs in zip(
                    self.moments,
                    PartMoments.of_trips(trip_part_counts(stack, conflict_state)),
                    strict=True,
                )
            ),
        )
        return advanced, checkpoints


def halves_at(older: Checkpoint, latest: Checkpoint) -> TripHalves:
    """The drift test's halves of the trips `latest` sums (all those recorded), cut at
    `older` (the first checkpoint with s >= H): the older half is its counts, the newer the
    rest."""
    return TripHalves(
        older=older.counts,
        newer=latest.counts - older.counts,
        n_older_trips=older.n_trips,
        n_newer_trips=latest.n_trips - older.n_trips,
    )
