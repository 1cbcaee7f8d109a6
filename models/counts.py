"""Transition counts: the sufficient statistic of a vehicle (docs/model.md, section 3).

`TransitionCounts` holds C, the (D+3) x (D+3) matrix of counted transitions over the states
0..D+2 (crash D+1, terminal T = D+2 last), with the trips and frames it came from. It holds only
what counting can produce, which the constructor checks:

    C[i, j] >= 0,    C[D+1, :] = 0,    C[T, :] = 0,    C[i, T] = 0 for i = 1..D

(the crash and terminal states are never left; a trip ends from state 0 only).

Counts add: a vehicle's statistic is the sum over its trips, all under one state space. Alongside
the matrix they keep the observations of state 0 keyed by traffic density (`StateZeroObservations`,
the data of the p0(k) fit): each transition out of state 0 that is not the trip's end is a stay
(to 0) or a move (to 1..D+1), so that

    stays = C[0, 0],    moves = C[0, 1] + ... + C[0, D+1].

Densities are binned (`density_key`, `per_frame_density_keys`: the one place keys are made):
a density becomes the nearest multiple of the bin (`DEFAULT_DENSITY_BIN_VEH_PER_KM`, 0.5
veh/km, or the caller's), stored in units of 0.01 veh/km. With densities at most
`MAX_DENSITY_VEH_PER_KM` (1,000) a vehicle has at most 1,000 / bin + 1 keys, however many
distinct densities its frames carried; docs/model.md says what the bin does to p0(k)'s fit.
Observations without a density are kept apart.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from models.errors import ConfigMismatchError, InvalidParameterError, InvalidTelemetryError
from models.states import StateSpace

#: Densities are stored as integers in units of 1 / DENSITY_SCALE veh/km.
DENSITY_SCALE = 100

#: Largest traffic density accepted, veh/km: above any road's (jam density is about 150 to
#: 200 per lane), and with the bin it bounds a vehicle's number of density keys.
MAX_DENSITY_VEH_PER_KM = 1000.0

#: The density bin, veh/km: the keys are multiples of it (a multiple of 0.01 itself).
DEFAULT_DENSITY_BIN_VEH_PER_KM = 0.5


def density_bin_keys(bin_veh_per_km: float) -> int:
    """The bin in key units (0.01 veh/km): a whole number >= 1."""
    keys = round(bin_veh_per_km * DENSITY_SCALE)
    if not (math.isfinite(bin_veh_per_km) and keys >= 1):
        raise InvalidParameterError(
            "density_bin_veh_per_km", bin_veh_per_km, "must be a finite number >= 0.01"
        )
    return keys


def read_only(array: NDArray[np.int64]) -> NDArray[np.int64]:
    """`array` itself, made read-only: counts once made are never changed."""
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
        nothing = read_only(np.zeros(0, dtype=np.int64))
        return cls(density_keys=nothing, stays=nothing, moves=nothing)

    @classmethod
    def at_density(
        cls,
        stays: int,
        moves: int,
        density_veh_per_km: float | None,
        *,
        bin_veh_per_km: float = DEFAULT_DENSITY_BIN_VEH_PER_KM,
    ) -> StateZeroObservations:
        """`stays` and `moves` all observed at one density (None: unknown), binned."""
        if density_veh_per_km is not None:
            # validates the density even with no observations
            density_key(density_veh_per_km, bin_veh_per_km=bin_veh_per_km)
        if stays == 0 and moves == 0:
            return cls.empty()
        if density_veh_per_km is None:
            nothing = read_only(np.zeros(0, dtype=np.int64))
            return cls(
                density_keys=nothing,
                stays=nothing,
                moves=nothing,
                unknown_stays=int(stays),
                unknown_moves=int(moves),
            )
        key = density_key(density_veh_per_km, bin_veh_per_km=bin_veh_per_km)
        return cls(
            density_keys=read_only(np.array([key], dtype=np.int64)),
            stays=read_only(np.array([stays], dtype=np.int64)),
            moves=read_only(np.array([moves], dtype=np.int64)),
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
            density_keys=read_only(unique.astype(np.int64)),
            stays=read_only(n_stays.astype(np.int64)),
            moves=read_only((n_all - n_stays).astype(np.int64)),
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
            density_keys=read_only(unique.astype(np.int64)),
            stays=read_only(stays),
            moves=read_only(moves),
            unknown_stays=sum(item.unknown_stays for item in observations),
            unknown_moves=sum(item.unknown_moves for item in observations),
        )


def density_key(
    density_veh_per_km: float, *, bin_veh_per_km: float = DEFAULT_DENSITY_BIN_VEH_PER_KM
) -> int:
    """A density (veh/km, finite, in [0, 1000]) as the key of its bin: the nearest multiple of
    the bin, in units of 0.01 veh/km."""
    if not 0.0 <= density_veh_per_km <= MAX_DENSITY_VEH_PER_KM:
        raise InvalidParameterError(
            "density_veh_per_km",
            density_veh_per_km,
            f"must be a number in [0, {MAX_DENSITY_VEH_PER_KM:g}]",
        )
    width = density_bin_keys(bin_veh_per_km)
    return round(density_veh_per_km * (DENSITY_SCALE / width)) * width


def scalar_density(density_veh_per_km: float | ArrayLike | None) -> float | None:
    """The density if it is one number (validated), else None."""
    if density_veh_per_km is None or np.ndim(density_veh_per_km) != 0:
        return None
    value = float(density_veh_per_km)  # type: ignore[arg-type]
    density_key(value)
    return value


def per_frame_density_keys(
    density_veh_per_km: float | ArrayLike | None,
    n: int,
    *,
    bin_veh_per_km: float = DEFAULT_DENSITY_BIN_VEH_PER_KM,
) -> NDArray[np.int64] | None:
    """Per-frame density keys (-1 where unknown; `density_key`'s bins), or None for a scalar
    or no density."""
    if density_veh_per_km is None or np.ndim(density_veh_per_km) == 0:
        scalar_density(density_veh_per_km)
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
    width = density_bin_keys(bin_veh_per_km)
    keys[known] = np.rint(density[known] * (DENSITY_SCALE / width)).astype(np.int64) * width
    return keys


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
        density_bin_veh_per_km: float = DEFAULT_DENSITY_BIN_VEH_PER_KM,
    ) -> TransitionCounts:
        """Counts given as a (D+3) x (D+3) matrix of non-negative integers (the density
        binned, `density_key`)."""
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
            state0=StateZeroObservations.at_density(
                stays, moves, density_veh_per_km, bin_veh_per_km=density_bin_veh_per_km
            ),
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
