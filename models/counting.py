"""Transition counts: the sufficient statistic of a vehicle (SPEC section 5).

Per trip, frames come at the configured period with increasing timestamps; a step longer than
1.5 frame periods splits the trip into segments, and the gap itself is not a transition.
Consecutive frames of a segment count C[i, j] += 1 over the (D+3) x (D+3) states; a segment
that ends in state 0 adds C[0, T] += 1, and one that ends in 1..D is *truncated* (no terminal
transition). Entering D+1 is one crash event; the frames after it are skipped until the next
frame in state 0, where the chain restarts without a transition into it (across segments too).
A segment that opens in the crash state is skipped the same way, without a crash event, since
the entry was not observed.

Counts add: a vehicle's statistic is the sum over its trips. Alongside the matrix they keep the
observations of state 0 keyed by traffic density (the data of the p0(k) fit): each transition
out of state 0 that is not the trip's end is a stay (to 0) or a move (to 1..D+1). Densities are
kept on a 0.01 veh/km grid, which bounds the table without changing any fit noticeably.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from models import _kernels
from models.errors import ConfigMismatchError, InvalidParameterError, InvalidTelemetryError
from models.states import StateSpace
from models.telemetry import Telemetry

#: Densities are stored as integers in units of 1 / DENSITY_SCALE veh/km.
DENSITY_SCALE = 100

#: Largest traffic density accepted, veh/km: far above any road's (about 200 per lane), and
#: small enough for its grid key to fit an int64.
MAX_DENSITY_VEH_PER_KM = 1e6

#: A step longer than this many frame periods splits a trip into segments.
SEGMENT_GAP_PERIODS = 1.5

_ERRORS: dict[int, tuple[str, str]] = {
    _kernels.T_NOT_FINITE: ("t_s", "must be a finite number"),
    _kernels.T_NOT_INCREASING: ("t_s", "timestamps must increase strictly"),
    _kernels.X_FOLLOW_NOT_FINITE: ("x_follow_m", "must be a finite number"),
    _kernels.V_FOLLOW_NOT_FINITE: ("v_follow_mps", "must be a finite number"),
    _kernels.V_FOLLOW_NEGATIVE: ("v_follow_mps", "speeds must be >= 0"),
    _kernels.X_LEAD_INFINITE: ("x_lead_m", "must be finite, or null when there is no leader"),
    _kernels.V_LEAD_MISSING: ("v_lead_mps", "is required when a leader is present"),
    _kernels.V_LEAD_NOT_FINITE: ("v_lead_mps", "must be a finite number"),
    _kernels.V_LEAD_NEGATIVE: ("v_lead_mps", "speeds must be >= 0"),
    _kernels.V_LEAD_WITHOUT_LEADER: ("v_lead_mps", "must be null when there is no leader"),
    _kernels.LENGTH_MISSING: ("length_m", "is required when a leader is present"),
    _kernels.LENGTH_NOT_FINITE: ("length_m", "must be a finite number"),
    _kernels.LENGTH_NEGATIVE: ("length_m", "must be >= 0"),
    _kernels.GAP_INFINITE: ("gap_m", "must be finite, or null when there is no leader"),
    _kernels.TTC_INFINITE: ("ttc_s", "must be finite, or null when not approaching"),
    _kernels.TTC_NEGATIVE: ("ttc_s", "must be >= 0"),
}


def _readonly(array: NDArray[np.int64]) -> NDArray[np.int64]:
    array.flags.writeable = False
    return array


@dataclass(frozen=True, slots=True, eq=False)
class StateZeroObservations:
    """Stays in and moves out of state 0, by traffic density (data of the p0(k) fit).

    `density_keys` are sorted, distinct densities in units of 0.01 veh/km; observations made
    without a density are kept apart in `unknown_stays` and `unknown_moves`.
    """

    density_keys: NDArray[np.int64]
    stays: NDArray[np.int64]
    moves: NDArray[np.int64]
    unknown_stays: int = 0
    unknown_moves: int = 0

    @classmethod
    def empty(cls) -> StateZeroObservations:
        """No observations."""
        nothing = _readonly(np.zeros(0, dtype=np.int64))
        return cls(density_keys=nothing, stays=nothing, moves=nothing)

    @classmethod
    def at_density(
        cls, stays: int, moves: int, density_veh_per_km: float | None
    ) -> StateZeroObservations:
        """`stays` and `moves` all observed at one density (None: unknown)."""
        if density_veh_per_km is not None:
            density_key(density_veh_per_km)  # validates the density even with no observations
        if stays == 0 and moves == 0:
            return cls.empty()
        if density_veh_per_km is None:
            nothing = _readonly(np.zeros(0, dtype=np.int64))
            return cls(
                density_keys=nothing,
                stays=nothing,
                moves=nothing,
                unknown_stays=int(stays),
                unknown_moves=int(moves),
            )
        key = density_key(density_veh_per_km)
        return cls(
            density_keys=_readonly(np.array([key], dtype=np.int64)),
            stays=_readonly(np.array([stays], dtype=np.int64)),
            moves=_readonly(np.array([moves], dtype=np.int64)),
        )

    @classmethod
    def from_arrays(
        cls, keys: NDArray[np.int64], stays: NDArray[np.bool_]
    ) -> StateZeroObservations:
        """Aggregate one observation per element: density key (-1: unknown) and stay flag."""
        known = keys >= 0
        unique, inverse = np.unique(keys[known], return_inverse=True)
        stay_known = stays[known]
        n_stays = np.bincount(inverse, weights=stay_known, minlength=unique.size)
        n_all = np.bincount(inverse, minlength=unique.size)
        return cls(
            density_keys=_readonly(unique.astype(np.int64)),
            stays=_readonly(n_stays.astype(np.int64)),
            moves=_readonly((n_all - n_stays).astype(np.int64)),
            unknown_stays=int(np.count_nonzero(stays[~known])),
            unknown_moves=int(np.count_nonzero(~stays[~known])),
        )

    @property
    def densities_veh_per_km(self) -> NDArray[np.float64]:
        """The densities of `density_keys`, in veh/km."""
        return self.density_keys / DENSITY_SCALE

    @property
    def total_stays(self) -> int:
        """All stays, with and without a density."""
        return int(self.stays.sum()) + self.unknown_stays

    @property
    def total_moves(self) -> int:
        """All moves, with and without a density."""
        return int(self.moves.sum()) + self.unknown_moves

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, StateZeroObservations):
            return NotImplemented
        return (
            np.array_equal(self.density_keys, other.density_keys)
            and np.array_equal(self.stays, other.stays)
            and np.array_equal(self.moves, other.moves)
            and (self.unknown_stays, self.unknown_moves)
            == (other.unknown_stays, other.unknown_moves)
        )

    __hash__ = None  # type: ignore[assignment]

    def __add__(self, other: StateZeroObservations) -> StateZeroObservations:
        return StateZeroObservations.total((self, other))

    @staticmethod
    def total(observations: Sequence[StateZeroObservations]) -> StateZeroObservations:
        """The sum of several in one step (what `+` gives, without the partial sums)."""
        keys = np.concatenate([item.density_keys for item in observations])
        unique, inverse = np.unique(keys, return_inverse=True)
        stays = np.zeros(unique.size, dtype=np.int64)
        moves = np.zeros(unique.size, dtype=np.int64)
        np.add.at(stays, inverse, np.concatenate([item.stays for item in observations]))
        np.add.at(moves, inverse, np.concatenate([item.moves for item in observations]))
        return StateZeroObservations(
            density_keys=_readonly(unique.astype(np.int64)),
            stays=_readonly(stays),
            moves=_readonly(moves),
            unknown_stays=sum(item.unknown_stays for item in observations),
            unknown_moves=sum(item.unknown_moves for item in observations),
        )


def density_key(density_veh_per_km: float) -> int:
    """A density (veh/km, finite, >= 0) on the 0.01 veh/km grid."""
    if not 0.0 <= density_veh_per_km <= MAX_DENSITY_VEH_PER_KM:
        raise InvalidParameterError(
            "density_veh_per_km",
            density_veh_per_km,
            f"must be a number in [0, {MAX_DENSITY_VEH_PER_KM:g}]",
        )
    return round(density_veh_per_km * DENSITY_SCALE)


@functools.lru_cache(maxsize=64)
def _impossible_transitions(n_states: int) -> NDArray[np.bool_]:
    """The transitions counts can never hold, for n = D + 3 states (read-only)."""
    crash, terminal = n_states - 2, n_states - 1
    impossible = np.zeros((n_states, n_states), dtype=np.bool_)
    impossible[crash, :] = True  # the crash state is absorbing: never left in the data
    impossible[terminal, :] = True
    impossible[1:, terminal] = True  # a trip ends from free driving only
    impossible.flags.writeable = False
    return impossible


@dataclass(frozen=True, slots=True, eq=False)
class TransitionCounts:
    """Transition counts of one vehicle (or trip) under one state space; they add.

    `matrix` is (D+3) x (D+3), terminal state last. `n_frames` counts the frames the counts
    came from; for counts uploaded as a matrix it is the number of transitions out of 0..D.
    """

    space: StateSpace
    matrix: NDArray[np.int64]
    state0: StateZeroObservations
    n_trips: int = 0
    n_frames: int = 0

    def __post_init__(self) -> None:
        # A private, read-only copy: the caller's array stays theirs.
        object.__setattr__(self, "matrix", np.array(self.matrix, dtype=np.int64))
        n = self.space.n_states
        if self.matrix.shape != (n, n):
            raise InvalidParameterError(
                "transition_counts", self.matrix.shape, f"must be {n} x {n} for D = {n - 3}"
            )
        if (self.matrix < 0).any():
            i, j = (int(v) for v in np.argwhere(self.matrix < 0)[0])
            raise InvalidParameterError(
                f"transition_counts[{i}][{j}]", int(self.matrix[i, j]), "counts must be >= 0"
            )
        crash = self.space.crash_state
        impossible = _impossible_transitions(n)
        if self.matrix[impossible].any():
            i, j = (int(v) for v in np.argwhere(impossible & (self.matrix != 0))[0])
            raise InvalidParameterError(
                f"transition_counts[{i}][{j}]",
                int(self.matrix[i, j]),
                "must be 0: the crash and terminal states are never left, and trips end "
                "from state 0 only",
            )
        stays = int(self.matrix[0, 0])
        moves = int(self.matrix[0, 1 : crash + 1].sum())
        if (self.state0.total_stays, self.state0.total_moves) != (stays, moves):
            raise InvalidParameterError(
                "state0",
                (self.state0.total_stays, self.state0.total_moves),
                f"state-0 observations disagree with the matrix ({stays} stays, {moves} moves)",
            )
        self.matrix.flags.writeable = False

    @classmethod
    def zeros(cls, space: StateSpace) -> TransitionCounts:
        """No data under `space`."""
        n = space.n_states
        return cls(
            space=space,
            matrix=np.zeros((n, n), dtype=np.int64),
            state0=StateZeroObservations.empty(),
        )

    @classmethod
    def from_matrix(
        cls,
        space: StateSpace,
        matrix: ArrayLike,
        *,
        n_trips: int = 0,
        density_veh_per_km: float | None = None,
    ) -> TransitionCounts:
        """Counts given as a (D+3) x (D+3) matrix of non-negative integers."""
        array = np.asarray(matrix)
        if array.dtype.kind == "f":
            with np.errstate(invalid="ignore"):
                bad = np.argwhere(~(np.isfinite(array) & (array == np.rint(array))))
            if bad.size:
                where = "".join(f"[{int(v)}]" for v in bad[0])
                raise InvalidParameterError(
                    f"transition_counts{where}", float(array[tuple(bad[0])]), "must be an integer"
                )
        elif array.dtype.kind not in "iub":
            raise InvalidParameterError("transition_counts", str(array.dtype), "must be integers")
        counts = array.astype(np.int64)
        if counts.ndim != 2:
            raise InvalidParameterError("transition_counts", counts.shape, "must be a matrix")
        if n_trips < 0:
            raise InvalidParameterError("n_trips", n_trips, "must be >= 0")
        crash = space.crash_state
        stays, moves = 0, 0
        if counts.shape == (space.n_states, space.n_states):
            stays, moves = int(counts[0, 0]), int(counts[0, 1 : crash + 1].sum())
        return cls(
            space=space,
            matrix=counts,
            state0=StateZeroObservations.at_density(stays, moves, density_veh_per_km),
            n_trips=n_trips,
            n_frames=int(counts[:crash, :].sum()) if counts.shape[0] > crash else 0,
        )

    @property
    def n_transitions(self) -> int:
        """All counted transitions, terminal ones included."""
        return int(self.matrix.sum())

    @property
    def n_crashes(self) -> int:
        """Crash events: transitions into D+1."""
        return int(self.matrix[:, self.space.crash_state].sum())

    @property
    def n_terminals(self) -> int:
        """Trip (segment) ends observed from state 0."""
        return int(self.matrix[0, self.space.terminal_state])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TransitionCounts):
            return NotImplemented
        return (
            self.space == other.space
            and np.array_equal(self.matrix, other.matrix)
            and self.state0 == other.state0
            and (self.n_trips, self.n_frames) == (other.n_trips, other.n_frames)
        )

    __hash__ = None  # type: ignore[assignment]

    def __add__(self, other: TransitionCounts) -> TransitionCounts:
        if not isinstance(other, TransitionCounts):
            return NotImplemented
        return TransitionCounts.total((self, other))

    @staticmethod
    def total(counts: Sequence[TransitionCounts]) -> TransitionCounts:
        """The sum of several counts under one space in one step (what `+` gives, checked
        once instead of once per partial sum)."""
        if not counts:
            raise InvalidParameterError("counts", [], "needs at least one")
        space = counts[0].space
        for item in counts[1:]:
            if item.space != space:
                raise ConfigMismatchError(
                    f"counts under {item.space} cannot be added to counts under {space}"
                )
        matrix = np.zeros_like(counts[0].matrix)
        for item in counts:  # in place: no N x (D+3) x (D+3) stack
            matrix += item.matrix
        return TransitionCounts(
            space=space,
            matrix=matrix,
            state0=StateZeroObservations.total([item.state0 for item in counts]),
            n_trips=sum(item.n_trips for item in counts),
            n_frames=sum(item.n_frames for item in counts),
        )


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


def count_trip(
    telemetry: Telemetry,
    space: StateSpace,
    *,
    density_veh_per_km: float | ArrayLike | None = None,
) -> TripSummary:
    """Count one trip's transitions in a single compiled pass (SPEC sections 1 and 5).

    `density_veh_per_km` is the trip's traffic density, or one value per frame (NaN where
    unknown), or None. Raises `InvalidTelemetryError` naming the field and frame of the first
    bad value; nothing is counted then.
    """
    starts = np.array([0, telemetry.n_frames], dtype=np.int64)
    return count_trips(telemetry, starts, space, density_veh_per_km=density_veh_per_km)[0]


def count_trips(
    telemetry: Telemetry,
    trip_starts: ArrayLike,
    space: StateSpace,
    *,
    density_veh_per_km: float | ArrayLike | None = None,
) -> list[TripSummary]:
    """Count the trips whose frames lie back to back in `telemetry`.

    `trip_starts` is the first frame of each trip followed by the number of frames. Densities:
    one for all trips, one per frame (NaN where unknown), or None. Frame indices in errors are
    positions in `telemetry`.
    """
    starts = np.ascontiguousarray(trip_starts, dtype=np.int64)
    n = telemetry.n_frames
    if starts.ndim != 1 or starts.size < 2 or starts[0] != 0 or starts[-1] != n:
        raise InvalidParameterError("trip_starts", starts.tolist()[:4], f"must run from 0 to {n}")
    sizes = np.diff(starts)
    if np.any(sizes <= 0):
        raise InvalidParameterError("trip_starts", "non-increasing", "every trip needs a frame")
    scalar = _scalar_density(density_veh_per_km)
    counter = TripCounter(space, capacity=sizes.size)
    trips = [counter.open() for _ in range(sizes.size)]
    counter.add(
        telemetry,
        np.repeat(np.asarray(trips, dtype=np.int64), sizes),
        density_veh_per_km=None if scalar is not None else density_veh_per_km,
    )
    return [counter.finish(trip, density_veh_per_km=scalar) for trip in trips]


def _scalar_density(density_veh_per_km: float | ArrayLike | None) -> float | None:
    """The density if it is one number (validated), else None."""
    if density_veh_per_km is None or np.ndim(density_veh_per_km) != 0:
        return None
    value = float(density_veh_per_km)  # type: ignore[arg-type]
    density_key(value)
    return value


class TripCounter:
    """Counts trips whose frames arrive in chunks, with rows of different trips interleaved.

    Open a trip to get its index, `add` chunks of rows (each row naming its trip; a trip's rows
    in time order), and `finish` each trip once its last row is in: the result is exactly what
    `count_trip` gives for the trip's frames posted alone. Memory grows with the number of open
    trips, not with the rows. `add` is atomic: on invalid input it raises and leaves every trip
    as it was, so the caller can drop the bad trip's rows and add the chunk again.
    """

    def __init__(self, space: StateSpace, *, capacity: int = 16) -> None:
        self.space = space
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

        self._carry = grow(getattr(self, "_carry", None), (_kernels.CARRY_WIDTH,), np.int64(0))
        self._last_t = grow(getattr(self, "_last_t", None), (), np.float64(0.0))
        self._counts = grow(getattr(self, "_counts", None), (n, n), np.int64(0))
        self._state_frames = grow(getattr(self, "_state_frames", None), (n - 1,), np.int64(0))
        self._summary = grow(
            getattr(self, "_summary", None), (_kernels.SUMMARY_WIDTH,), np.int64(0)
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
        self._carry[trips, _kernels.CARRY_PREVIOUS] = -1
        self._carry[trips, _kernels.CARRY_LAST_FRAME] = -1
        self._carry[trips, _kernels.CARRY_CHUNK] = -1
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
        per_frame = _per_frame_density(density_veh_per_km, n)
        self._densities_seen = self._densities_seen or per_frame is not None
        self._chunk += 1
        room = min(n, self._size)
        saved = (
            np.empty((room, _kernels.CARRY_WIDTH), dtype=np.int64),
            np.empty(room),
            np.empty((room, *self._counts.shape[1:]), dtype=np.int64),
            np.empty((room, self._state_frames.shape[1]), dtype=np.int64),
            np.empty((room, _kernels.SUMMARY_WIDTH), dtype=np.int64),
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
        n_obs = _kernels.count_rows(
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
        if error[0] != _kernels.OK or closed.size:
            for array, values in zip(self._state_arrays(), saved, strict=True):
                array[touched] = values[: touched.size]
            if closed.size:
                raise InvalidParameterError("trip_of_row", int(closed[0]), "names no open trip")
            field_name, reason = _ERRORS[int(error[0])]
            raise InvalidTelemetryError(field_name, int(error[1]), reason)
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
        last_rows = self._carry[touched, _kernels.CARRY_LAST_FRAME]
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

        A record is the state space's settings and whether this counter has seen densities
        (`add` records observations by density from then on), a bitmap of the trip's nonzero
        64-bit words of state and those words (most of its (D+3)^2 counts are zero), then its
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
        nonzero = words != 0
        bitmaps = np.zeros((indices.size, self._bitmap_bytes()), dtype=np.uint8)
        packed = np.packbits(nonzero, axis=1)
        bitmaps[:, : packed.shape[1]] = packed
        values = words[nonzero]
        ends = np.cumsum(np.count_nonzero(nonzero, axis=1)).tolist()
        header = self._header(self._densities_seen).tobytes()
        records = []
        begin = 0
        for position, trip in enumerate(indices.tolist()):
            found = self._observations[trip]
            tail = (
                np.array([-1], dtype=np.int64)
                if found is None
                else np.concatenate(
                    (
                        [found.density_keys.size, found.unknown_stays, found.unknown_moves],
                        found.density_keys,
                        found.stays,
                        found.moves,
                    )
                ).astype(np.int64)
            )
            end = ends[position]
            records.append(
                header + bitmaps[position].tobytes() + values[begin:end].tobytes() + tail.tobytes()
            )
            begin = end
        self._close(indices)
        return records

    def resume(self, records: Sequence[bytes]) -> NDArray[np.int64]:
        """Reopen suspended trips (records from `suspend`); their new indices, in order.

        Records of another state space, or not made by `suspend`, are refused before any trip
        is opened.
        """
        widths = self._widths()
        width, bitmap = sum(widths), self._bitmap_bytes()
        words = np.zeros((len(records), width), dtype=np.int64)
        observations: list[StateZeroObservations | None] = []
        densities_seen = False
        for position, record in enumerate(records):
            found = self._unpack(record, words[position], width, bitmap)
            if found is False:
                raise InvalidParameterError(
                    "records",
                    position,
                    "is not a suspended trip of a counter with this state space",
                )
            observations.append(found)
            flag = np.frombuffer(record, dtype=np.int64, count=1, offset=_HEADER_BYTES - 8)
            densities_seen = densities_seen or bool(flag[0])
        # A trip from a counter that records observations by density goes on being recorded
        # so (its last frame's density key carries over to the next chunk).
        self._densities_seen = self._densities_seen or densities_seen
        trips = self.open_many(len(records))
        start = 0
        for array, columns in zip(self._suspended_arrays(), widths, strict=True):
            values = words[:, start : start + columns]
            array[trips] = values.view(array.dtype).reshape((trips.size, *array.shape[1:]))
            start += columns
        # The chunk stamp is the old counter's: were it kept, a chunk of this counter with the
        # same number would take the trip as saved for undo already.
        self._carry[trips, _kernels.CARRY_CHUNK] = -1
        for trip, found in zip(trips.tolist(), observations, strict=True):
            self._observations[trip] = found
        return trips

    def _unpack(
        self, record: bytes, words: NDArray[np.int64], width: int, bitmap: int
    ) -> StateZeroObservations | Literal[False] | None:
        """Fill `words` from a record; its observations, or False if it is not a record of
        this counter's state space."""
        if len(record) % 8 or len(record) < _HEADER_BYTES + bitmap + 8:
            return False
        header = np.frombuffer(record, dtype=np.int64, count=_HEADER_BYTES // 8)
        if not (np.array_equal(header[:-1], self._header(False)[:-1]) and 0 <= header[-1] <= 1):
            return False
        nonzero = np.unpackbits(
            np.frombuffer(record, dtype=np.uint8, count=bitmap, offset=_HEADER_BYTES), count=width
        ).astype(np.bool_)
        n_values = int(np.count_nonzero(nonzero))
        start = _HEADER_BYTES + bitmap
        if len(record) < start + 8 * n_values + 8:
            return False
        words[nonzero] = np.frombuffer(record, dtype=np.int64, count=n_values, offset=start)
        return _observations_of(np.frombuffer(record, dtype=np.int64, offset=start + 8 * n_values))

    def _suspended_arrays(self) -> tuple[NDArray[Any], ...]:
        """The per-trip arrays of a trip's state (64-bit each), as `suspend` writes them."""
        return (*self._state_arrays(), self._last_key)

    def _header(self, densities_seen: bool) -> NDArray[np.int64]:
        """A record's first words: the state space's settings (floats as their bits), then
        whether the counter had seen densities."""
        space = self.space
        settings = np.array(
            [space.frame_period_s, space.detect_s, space.deadline_s], dtype=np.float64
        )
        return np.concatenate(
            (
                [space.n_intervals, space.conflict_state],
                settings.view(np.int64),
                [int(densities_seen)],
            )
        ).astype(np.int64)

    def _bitmap_bytes(self) -> int:
        """Bytes of a record's bitmap: one bit per word of state, padded to whole words."""
        return 8 * -(-sum(self._widths()) // 64)

    def _widths(self) -> list[int]:
        """How many 64-bit words each of `_suspended_arrays` holds per trip."""
        n = self.space.n_states
        return [_kernels.CARRY_WIDTH, 1, n * n, n - 1, _kernels.SUMMARY_WIDTH, 1, 1, 1]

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
        _scalar_density(density_veh_per_km)  # validated before anything changes
        _kernels.close_trips(indices, self._carry, self._counts, self._summary)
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
                    stays[position], moves[position], density_veh_per_km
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
                    state_frames=_readonly(state_frames[position]),
                    n_segments=summary[_kernels.SUMMARY_SEGMENTS],
                    n_truncated_segments=summary[_kernels.SUMMARY_TRUNCATED_SEGMENTS],
                    n_skipped_frames=summary[_kernels.SUMMARY_SKIPPED_FRAMES],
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


#: Bytes of a suspended record's header (`TripCounter._header`).
_HEADER_BYTES = 6 * 8


def _observations_of(words: NDArray[np.int64]) -> StateZeroObservations | Literal[False] | None:
    """The state-0 observations at the end of a suspended record; False if malformed."""
    if words.size == 1 and words[0] == -1:
        return None
    if words.size < 3 or words[0] < 0 or words.size != 3 + 3 * int(words[0]):
        return False
    m = int(words[0])
    keys, stays, moves = (np.array(words[3 + k * m : 3 + (k + 1) * m]) for k in range(3))
    return StateZeroObservations(
        density_keys=_readonly(keys),
        stays=_readonly(stays),
        moves=_readonly(moves),
        unknown_stays=int(words[1]),
        unknown_moves=int(words[2]),
    )


def _per_frame_density(
    density_veh_per_km: float | ArrayLike | None, n: int
) -> NDArray[np.int64] | None:
    """Per-frame density keys (-1 where unknown), or None for a scalar or no density."""
    if density_veh_per_km is None or np.ndim(density_veh_per_km) == 0:
        _scalar_density(density_veh_per_km)
        return None
    density = np.asarray(density_veh_per_km, dtype=np.float64)
    if density.shape != (n,):
        raise InvalidTelemetryError(
            "density_veh_per_km", None, f"has {density.size} values but there are {n} frames"
        )
    bad = np.flatnonzero(
        ~np.isnan(density) & ~((density >= 0.0) & (density <= MAX_DENSITY_VEH_PER_KM))
    )
    if bad.size:
        raise InvalidTelemetryError(
            "density_veh_per_km",
            int(bad[0]),
            f"must be a number in [0, {MAX_DENSITY_VEH_PER_KM:g}], or null",
        )
    keys = np.full(n, -1, dtype=np.int64)
    known = ~np.isnan(density)
    keys[known] = np.rint(density[known] * DENSITY_SCALE).astype(np.int64)
    return keys
