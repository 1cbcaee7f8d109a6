"""Counting trips whose frames arrive in chunks, rows of different trips interleaved
(docs/model.md, section 3).

The rules, per trip: frames come at the configured period with increasing timestamps; a step
longer than `SEGMENT_GAP_PERIODS` frame periods splits the trip into segments, and the gap
itself is not a transition. Consecutive frames of a segment count C[i, j] += 1 over the
(D+3) x (D+3) states; a segment that ends in state 0 adds C[0, T] += 1, and one that ends in
1..D is *truncated* (no terminal transition). Entering D+1 is one crash event; the frames after
it are skipped until the next frame in state 0, where the chain restarts without a transition
into it (across segments too). A segment that opens in the crash state is skipped the same way,
without a crash event, since the entry was not observed.

`TripCounter` runs them in one compiled pass (`models._kernels.counting_pass`) that carries each
open trip's state from row to row and from chunk to chunk, so that a trip counts exactly as if
its frames had come alone, whatever the chunks and the interleaving; `finish` gives its
`TripSummary`. A trip can be suspended as a compact record (`models.trip_records`) and resumed,
here or in another counter, as if it had stayed open.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from models._kernels import counting_pass
from models.counts import (
    DEFAULT_DENSITY_BIN_VEH_PER_KM,
    StateZeroObservations,
    TransitionCounts,
    density_bin_keys,
    per_frame_density_keys,
    read_only,
    scalar_density,
)
from models.errors import InvalidParameterError
from models.states import StateSpace
from models.telemetry import Telemetry
from models.trip_records import decode_records, encode_records

#: A step longer than this many frame periods splits a trip into segments.
SEGMENT_GAP_PERIODS = 1.5


@dataclass(frozen=True, slots=True)
class TripSummary:
    """What one trip's telemetry gave: its counts and what the pass saw."""

    counts: TransitionCounts
    state_frames: NDArray[np.int64] = field(repr=False)
    """Frames observed in each state 0..D+1 (all frames, skipped ones included)."""
    n_segments: int
    n_truncated_segments: int
    n_skipped_frames: int
    min_ttc_s: float
    """Smallest TTC of the trip (0 at contact, +inf if never approaching)."""

    @property
    def n_frames(self) -> int:
        """Frames of the trip."""
        return self.counts.n_frames

    @property
    def n_crashes(self) -> int:
        """Crash events of the trip."""
        return self.counts.n_crashes

    @property
    def truncated(self) -> bool:
        """Whether a segment ended outside state 0 and the crash: the trip's end is unseen."""
        return self.n_truncated_segments > 0


class TripCounter:
    """Counts trips whose frames arrive in chunks, with rows of different trips interleaved.

    Open a trip to get its index, `add` chunks of rows (each row naming its trip; a trip's rows
    in time order), and `finish` each trip once its last row is in: the result is exactly what
    `count_trip` gives for the trip's frames posted alone. Memory grows with the number of open
    trips, not with the rows. `add` is atomic: on invalid input it raises and leaves every trip
    as it was, so the caller can drop the bad trip's rows and add the chunk again.
    """

    def __init__(
        self,
        space: StateSpace,
        *,
        capacity: int = 16,
        density_bin_veh_per_km: float = DEFAULT_DENSITY_BIN_VEH_PER_KM,
    ) -> None:
        self.space = space
        density_bin_keys(density_bin_veh_per_km)  # validated once
        self.density_bin_veh_per_km = density_bin_veh_per_km
        self._edges = np.ascontiguousarray(space.ttc_edges_s[::-1])
        self._max_step_s = SEGMENT_GAP_PERIODS * space.frame_period_s
        self._free: list[int] = []
        self._size = 0
        self._chunk = 0
        self._densities_seen = False  # whether any chunk so far came with densities
        self._allocate(max(1, capacity))

    def _allocate(self, capacity: int) -> None:
        n, old = self.space.n_states, self._size

        def grow(array: NDArray[Any] | None, shape: tuple[int, ...], fill: Any) -> NDArray[Any]:
            fresh = np.full((capacity, *shape), fill, dtype=type(fill))
            if array is not None:
                fresh[:old] = array[:old]
            return fresh

        self._carry = grow(getattr(self, "_carry", None), (counting_pass.CARRY_WIDTH,), np.int64(0))
        self._last_t = grow(getattr(self, "_last_t", None), (), np.float64(0.0))
        self._counts = grow(getattr(self, "_counts", None), (n, n), np.int64(0))
        self._state_frames = grow(getattr(self, "_state_frames", None), (n - 1,), np.int64(0))
        self._summary = grow(
            getattr(self, "_summary", None), (counting_pass.SUMMARY_WIDTH,), np.int64(0)
        )
        self._min_ttc = grow(getattr(self, "_min_ttc", None), (), np.float64(np.inf))
        self._n_frames = grow(getattr(self, "_n_frames", None), (), np.int64(0))
        self._last_key = grow(getattr(self, "_last_key", None), (), np.int64(-1))
        observations: list[StateZeroObservations | None] = getattr(self, "_observations", [])
        self._observations = observations + [None] * (capacity - len(observations))
        self._open = grow(getattr(self, "_open", None), (), np.bool_(False))
        self._capacity = capacity

    def open(self) -> int:
        """A fresh trip; returns its index."""
        return int(self.open_many(1)[0])

    def open_many(self, count: int) -> NDArray[np.int64]:
        """`count` fresh trips; their indices."""
        reused = [self._free.pop() for _ in range(min(count, len(self._free)))]
        fresh = count - len(reused)
        if self._size + fresh > self._capacity:
            self._allocate(max(2 * self._capacity, self._size + fresh))
        trips = np.array(reused + list(range(self._size, self._size + fresh)), dtype=np.int64)
        self._size += fresh
        self._reset(trips)
        self._open[trips] = True
        return trips

    def _reset(self, trips: int | NDArray[np.int64]) -> None:
        self._carry[trips] = 0
        self._carry[trips, counting_pass.CARRY_PREVIOUS] = -1
        self._carry[trips, counting_pass.CARRY_LAST_FRAME] = -1
        self._carry[trips, counting_pass.CARRY_CHUNK] = -1
        self._last_t[trips] = 0.0
        self._counts[trips] = 0
        self._state_frames[trips] = 0
        self._summary[trips] = 0
        self._min_ttc[trips] = np.inf
        self._n_frames[trips] = 0
        self._last_key[trips] = -1
        for trip in np.atleast_1d(trips).tolist():
            self._observations[trip] = None

    def add(
        self,
        telemetry: Telemetry,
        trip_of_row: ArrayLike,
        *,
        density_veh_per_km: ArrayLike | None = None,
    ) -> None:
        """Count a chunk of rows; `trip_of_row[k]` is the open trip of row k.

        `density_veh_per_km` is one density per row (NaN where unknown), or None. Errors name
        the row index within this chunk.
        """
        n = telemetry.n_frames
        rows = np.ascontiguousarray(trip_of_row, dtype=np.int64).view()
        rows.flags.writeable = False  # one compiled variant, whatever the caller passes
        if rows.shape != (n,):
            raise InvalidParameterError("trip_of_row", rows.shape, f"needs one trip per row ({n})")
        if n and (int(rows.min()) < 0 or int(rows.max()) >= self._size):
            raise InvalidParameterError("trip_of_row", "out of range", "names no open trip")
        per_frame = per_frame_density_keys(
            density_veh_per_km, n, bin_veh_per_km=self.density_bin_veh_per_km
        )
        self._densities_seen = self._densities_seen or per_frame is not None
        self._chunk += 1
        room = min(n, self._size)
        saved = (
            np.empty((room, counting_pass.CARRY_WIDTH), dtype=np.int64),
            np.empty(room),
            np.empty((room, *self._counts.shape[1:]), dtype=np.int64),
            np.empty((room, self._state_frames.shape[1]), dtype=np.int64),
            np.empty((room, counting_pass.SUMMARY_WIDTH), dtype=np.int64),
            np.empty(room),
            np.empty(room, dtype=np.int64),
        )
        touched = np.empty(room, dtype=np.int64)
        # Observations are kept per density once any chunk had densities; before, the
        # trip's density (if any) is given to all of them at finish.
        record = self._densities_seen
        state0_from = np.empty(n if record else 0, dtype=np.int64)
        state0_to = np.empty(n if record else 0, dtype=np.int64)
        state0_stays = np.empty(n if record else 0, dtype=np.bool_)
        error = np.zeros(3, dtype=np.int64)
        n_obs = counting_pass.count_rows(
            telemetry.source_code,
            telemetry.t_s,
            telemetry.x_follow_m,
            telemetry.v_follow_mps,
            telemetry.x_lead_m,
            telemetry.v_lead_mps,
            telemetry.length_m,
            telemetry.gap_m,
            telemetry.ttc_s,
            rows,
            self._edges,
            self._max_step_s,
            self._chunk,
            self._carry,
            self._last_t,
            self._counts,
            self._state_frames,
            self._summary,
            self._min_ttc,
            self._n_frames,
            touched,
            *saved,
            record,
            state0_from,
            state0_to,
            state0_stays,
            error,
        )
        touched = touched[: error[2]]
        closed = touched[~self._open[touched]]
        if error[0] != counting_pass.OK or closed.size:
            for array, values in zip(self._state_arrays(), saved, strict=True):
                array[touched] = values[: touched.size]
            if closed.size:
                raise InvalidParameterError("trip_of_row", int(closed[0]), "names no open trip")
            raise counting_pass.telemetry_error(int(error[0]), int(error[1]))
        if not record:
            return
        row_keys = per_frame if per_frame is not None else np.full(n, -1, dtype=np.int64)
        source = state0_from[:n_obs]
        trip_of_obs = rows[state0_to[:n_obs]]
        keys = np.where(source >= 0, row_keys[np.maximum(source, 0)], self._last_key[trip_of_obs])
        stays = state0_stays[:n_obs]
        order = np.argsort(trip_of_obs, kind="stable")
        trips, starts = np.unique(trip_of_obs[order], return_index=True)
        ends = np.append(starts[1:], order.size)[: starts.size]
        for trip, lo, hi in zip(trips.tolist(), starts.tolist(), ends.tolist(), strict=True):
            mine = order[lo:hi]
            found = StateZeroObservations.from_arrays(keys[mine], stays[mine])
            previous = self._observations[trip]
            self._observations[trip] = found if previous is None else previous + found
        last_rows = self._carry[touched, counting_pass.CARRY_LAST_FRAME]
        self._last_key[touched] = row_keys[last_rows]

    @property
    def n_open(self) -> int:
        """How many trips are open."""
        return self._size - len(self._free)

    def suspend(self, trips: ArrayLike) -> list[bytes]:
        """Take open trips out of the counter, each as a record of its counting state, and
        free their indices. `resume` (here, or in another counter of the same state space)
        reopens them exactly where they were: a trip suspended between chunks and resumed
        counts as if it had stayed open. A caller with more trips open than it wants to hold
        in memory keeps some as records (on disk) instead.

        A record (`models.trip_records`) holds the state space's settings and whether this
        counter has seen densities (`add` records observations by density from then on), the
        trip's nonzero 64-bit words of state (most of its (D+3)^2 counts are zero), then its
        state-0 observations.
        """
        indices = self._open_indices(trips)
        words = np.concatenate(
            [
                array[indices].reshape(indices.size, width).view(np.int64)
                for array, width in zip(self._suspended_arrays(), self._widths(), strict=True)
            ],
            axis=1,
        )
        records = encode_records(
            self.space,
            words,
            [self._observations[trip] for trip in indices.tolist()],
            densities_seen=self._densities_seen,
        )
        self._close(indices)
        return records

    def resume(self, records: Sequence[bytes]) -> NDArray[np.int64]:
        """Reopen suspended trips (records from `suspend`); their new indices, in order.

        Records of another state space, or not made by `suspend`, are refused before any trip
        is opened.
        """
        widths = self._widths()
        suspended = decode_records(self.space, records, sum(widths))
        # A trip from a counter that records observations by density goes on being recorded
        # so (its last frame's density key carries over to the next chunk).
        self._densities_seen = self._densities_seen or suspended.densities_seen
        trips = self.open_many(len(records))
        start = 0
        for array, columns in zip(self._suspended_arrays(), widths, strict=True):
            values = suspended.words[:, start : start + columns]
            array[trips] = values.view(array.dtype).reshape((trips.size, *array.shape[1:]))
            start += columns
        # The chunk stamp is the old counter's: were it kept, a chunk of this counter with the
        # same number would take the trip as saved for undo already.
        self._carry[trips, counting_pass.CARRY_CHUNK] = -1
        for trip, found in zip(trips.tolist(), suspended.observations, strict=True):
            self._observations[trip] = found
        return trips

    def _suspended_arrays(self) -> tuple[NDArray[Any], ...]:
        """The per-trip arrays of a trip's state (64-bit each), as `suspend` writes them."""
        return (*self._state_arrays(), self._last_key)

    def _widths(self) -> list[int]:
        """How many 64-bit words each of `_suspended_arrays` holds per trip."""
        n = self.space.n_states
        return [counting_pass.CARRY_WIDTH, 1, n * n, n - 1, counting_pass.SUMMARY_WIDTH, 1, 1, 1]

    def _state_arrays(self) -> tuple[NDArray[Any], ...]:
        """The per-trip arrays a chunk changes, in the kernel's `saved_*` order."""
        return (
            self._carry,
            self._last_t,
            self._counts,
            self._state_frames,
            self._summary,
            self._min_ttc,
            self._n_frames,
        )

    def finish(self, trip: int, *, density_veh_per_km: float | None = None) -> TripSummary:
        """End a trip (terminal transition or truncation) and free its index.

        `density_veh_per_km` is the trip's density for state-0 observations that had none.
        """
        if not (0 <= trip < self._size and self._open[trip]):
            raise InvalidParameterError("trip", trip, "is not an open trip")
        return self.finish_many([trip], density_veh_per_km=density_veh_per_km)[0]

    def finish_many(
        self, trips: ArrayLike, *, density_veh_per_km: float | None = None
    ) -> list[TripSummary]:
        """`finish` for several trips at once (each given the same density): their summaries,
        in order."""
        indices = self._open_indices(trips)
        scalar_density(density_veh_per_km)  # validated before anything changes
        counting_pass.close_trips(indices, self._carry, self._counts, self._summary)
        matrices = self._counts[indices]
        crash = self.space.crash_state
        stays = matrices[:, 0, 0].tolist()
        moves = matrices[:, 0, 1 : crash + 1].sum(axis=1).tolist()
        state_frames = self._state_frames[indices]
        summaries = self._summary[indices].tolist()
        min_ttc = self._min_ttc[indices].tolist()
        n_frames = self._n_frames[indices].tolist()
        results = []
        for position, trip in enumerate(indices.tolist()):
            found = self._observations[trip]
            if found is None:
                state0 = StateZeroObservations.at_density(
                    stays[position],
                    moves[position],
                    density_veh_per_km,
                    bin_veh_per_km=self.density_bin_veh_per_km,
                )
            else:
                # Unrecorded observations, and recorded ones without a density, get the trip's.
                known = StateZeroObservations(
                    density_keys=found.density_keys, stays=found.stays, moves=found.moves
                )
                state0 = known + StateZeroObservations.at_density(
                    stays[position] - known.total_stays,
                    moves[position] - known.total_moves,
                    density_veh_per_km,
                    bin_veh_per_km=self.density_bin_veh_per_km,
                )
            summary = summaries[position]
            results.append(
                TripSummary(
                    counts=TransitionCounts(
                        space=self.space,
                        matrix=matrices[position],
                        state0=state0,
                        n_trips=1,
                        n_frames=n_frames[position],
                    ),
                    state_frames=read_only(state_frames[position]),
                    n_segments=summary[counting_pass.SUMMARY_SEGMENTS],
                    n_truncated_segments=summary[counting_pass.SUMMARY_TRUNCATED_SEGMENTS],
                    n_skipped_frames=summary[counting_pass.SUMMARY_SKIPPED_FRAMES],
                    min_ttc_s=min_ttc[position],
                )
            )
        self._close(indices)
        return results

    def _open_indices(self, trips: ArrayLike) -> NDArray[np.int64]:
        """`trips` as distinct open trips' indices, or an error naming them."""
        indices = np.asarray(trips, dtype=np.int64).reshape(-1)
        bad = indices[(indices < 0) | (indices >= self._size)]
        if bad.size or not self._open[indices].all() or np.unique(indices).size != indices.size:
            raise InvalidParameterError("trips", "not open", "must name distinct open trips")
        return indices

    def _close(self, indices: NDArray[np.int64]) -> None:
        """Free the trips' indices for new trips."""
        self._reset(indices)
        self._open[indices] = False
        self._free.extend(indices.tolist())
