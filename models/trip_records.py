"""Records of suspended trips: `TripCounter.suspend` writes them, `TripCounter.resume` reads them.

A record is a run of int64 words (machine byte order), in this order:

* the header, `HEADER_BYTES` long: D and c, the frame period, detect and deadline times
  (float64, as their bits), then 1 if the counter had seen densities, else 0;
* a bitmap of the trip's words of state, one bit each (set where the word is nonzero), padded
  to whole words;
* the nonzero words, in order (most of a trip's (D+3)^2 counts are zero);
* the trip's state-0 observations: -1 if none were recorded, else m, the unknown stays and
  moves, then m density keys, m stays and m moves.

What the words of state mean is the counter's business; the format needs only how many a trip
has, which the state space fixes. A record is read back only under the same state space: its
header must match the reader's settings bit for bit, its lengths must add up, and a set of
records with one that does not is refused whole.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from models.counts import StateZeroObservations, read_only
from models.errors import InvalidParameterError
from models.states import StateSpace

#: Bytes of a record's header (`header`).
HEADER_BYTES = 6 * 8


@dataclass(frozen=True, slots=True)
class SuspendedTrips:
    """Trips read back from their records, in the records' order."""

    words: NDArray[np.int64]
    """The trips' words of state, one row a trip, the zero words restored."""
    observations: list[StateZeroObservations | None]
    """Each trip's recorded state-0 observations (None: none were recorded)."""
    densities_seen: bool
    """Whether any of the records came from a counter that had seen densities."""


def header(space: StateSpace, *, densities_seen: bool) -> NDArray[np.int64]:
    """A record's first words: the state space's settings (floats as their bits), then
    whether the counter had seen densities."""
    settings = np.array([space.frame_period_s, space.detect_s, space.deadline_s], dtype=np.float64)
    return np.concatenate(
        (
            [space.n_intervals, space.conflict_state],
            settings.view(np.int64),
            [int(densities_seen)],
        )
    ).astype(np.int64)


def bitmap_bytes(width: int) -> int:
    """Bytes of a record's bitmap for `width` words of state: one bit a word, padded to whole
    words."""
    return 8 * -(-width // 64)


def encode_records(
    space: StateSpace,
    words: NDArray[np.int64],
    observations: Sequence[StateZeroObservations | None],
    *,
    densities_seen: bool,
) -> list[bytes]:
    """One record per row of `words` (a trip's words of state) and its trip's observations."""
    nonzero = words != 0
    bitmaps = np.zeros((words.shape[0], bitmap_bytes(words.shape[1])), dtype=np.uint8)
    packed = np.packbits(nonzero, axis=1)
    bitmaps[:, : packed.shape[1]] = packed
    values = words[nonzero]
    ends = np.cumsum(np.count_nonzero(nonzero, axis=1)).tolist()
    first = header(space, densities_seen=densities_seen).tobytes()
    records = []
    begin = 0
    for position, found in enumerate(observations):
        end = ends[position]
        records.append(
            first
            + bitmaps[position].tobytes()
            + values[begin:end].tobytes()
            + _words_of(found).tobytes()
        )
        begin = end
    return records


def decode_records(space: StateSpace, records: Sequence[bytes], width: int) -> SuspendedTrips:
    """The trips of `records`, each of `width` words of state.

    Raises `InvalidParameterError` naming the first record that is not one of a trip under
    `space`.
    """
    bitmap = bitmap_bytes(width)
    words = np.zeros((len(records), width), dtype=np.int64)
    observations: list[StateZeroObservations | None] = []
    densities_seen = False
    for position, record in enumerate(records):
        found = _unpack(space, record, words[position], width, bitmap)
        if found is False:
            raise InvalidParameterError(
                "records",
                position,
                "is not a suspended trip of a counter with this state space",
            )
        observations.append(found)
        flag = np.frombuffer(record, dtype=np.int64, count=1, offset=HEADER_BYTES - 8)
        densities_seen = densities_seen or bool(flag[0])
    return SuspendedTrips(words=words, observations=observations, densities_seen=densities_seen)


def _unpack(
    space: StateSpace, record: bytes, words: NDArray[np.int64], width: int, bitmap: int
) -> StateZeroObservations | Literal[False] | None:
    """Fill `words` from a record; its observations, or False if it is not a record of a trip
    under `space`."""
    if len(record) % 8 or len(record) < HEADER_BYTES + bitmap + 8:
        return False
    found = np.frombuffer(record, dtype=np.int64, count=HEADER_BYTES // 8)
    expected = header(space, densities_seen=False)
    if not (np.array_equal(found[:-1], expected[:-1]) and 0 <= found[-1] <= 1):
        return False
    nonzero = np.unpackbits(
        np.frombuffer(record, dtype=np.uint8, count=bitmap, offset=HEADER_BYTES), count=width
    ).astype(np.bool_)
    n_values = int(np.count_nonzero(nonzero))
    start = HEADER_BYTES + bitmap
    if len(record) < start + 8 * n_values + 8:
        return False
    words[nonzero] = np.frombuffer(record, dtype=np.int64, count=n_values, offset=start)
    return _observations_of(np.frombuffer(record, dtype=np.int64, offset=start + 8 * n_values))


def _words_of(observations: StateZeroObservations | None) -> NDArray[np.int64]:
    """The state-0 observations at the end of a record."""
    if observations is None:
        return np.array([-1], dtype=np.int64)
    return np.concatenate(
        (
            [
                observations.density_keys.size,
                observations.unknown_stays,
                observations.unknown_moves,
            ],
            observations.density_keys,
            observations.stays,
            observations.moves,
        )
    ).astype(np.int64)


def _observations_of(words: NDArray[np.int64]) -> StateZeroObservations | Literal[False] | None:
    """The state-0 observations at the end of a record; False if malformed."""
    if words.size == 1 and words[0] == -1:
        return None
    if words.size < 3 or words[0] < 0 or words.size != 3 + 3 * int(words[0]):
        return False
    m = int(words[0])
    keys, stays, moves = (np.array(words[3 + k * m : 3 + (k + 1) * m]) for k in range(3))
    return StateZeroObservations(
        density_keys=read_only(keys),
        stays=read_only(stays),
        moves=read_only(moves),
        unknown_stays=int(words[1]),
        unknown_moves=int(words[2]),
    )
