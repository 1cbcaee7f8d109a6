"""Model values to and from their stored JSON form, and model errors to request fields."""

from __future__ import annotations

import math
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.errors import FieldIssue, InvalidInputError, LimitExceededError
from app.schemas.common import ResolvedStateSpace, StateSpaceConfig
from app.schemas.profiles import P0ModelOut, ProfileOut
from models import (
    PARTS,
    InvalidParameterError,
    InvalidTelemetryError,
    P0Model,
    PartMoments,
    StateSpace,
    StateSpaceTooLargeError,
    StateZeroObservations,
    TransitionCounts,
)


class fields_under:  # noqa: N801 - a context manager, named as one
    """Re-raise model errors as InvalidInputError whose field sits under `prefix` of the request.

    A class rather than a generator-based context manager: quotes enter several per request,
    and this costs a fifth as much.
    """

    __slots__ = ("prefix",)

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix

    def __enter__(self) -> None:
        return None

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        prefix = self.prefix
        if isinstance(exc, InvalidTelemetryError):
            field = f"{prefix}.{exc.field}" if prefix else exc.field
            raise InvalidInputError(
                f"{field}[{exc.index}]: {exc.reason}"
                if exc.index is not None
                else f"{field}: {exc.reason}",
                [FieldIssue(field, exc.reason, exc.index)],
            ) from exc
        if isinstance(exc, InvalidParameterError):
            field = f"{prefix}.{exc.field}" if prefix else exc.field
            raise InvalidInputError(
                f"{field} = {exc.value!r}: {exc.reason}", [FieldIssue(field, exc.reason)]
            ) from exc


def finite_or_none(value: float) -> float | None:
    """JSON has no inf or NaN: they become null (with a flag beside them in the contract)."""
    return float(value) if math.isfinite(value) else None


def space_from_config(config: StateSpaceConfig, *, max_intervals: int) -> StateSpace:
    """The state space of a request's config, with errors under `config`; a D over
    `max_intervals` is refused (`LimitExceededError` naming the setting that made D large)
    before anything of size D is built."""
    try:
        with fields_under("config"):
            return StateSpace.from_config(**config.model_dump(), max_intervals=max_intervals)
    except StateSpaceTooLargeError as exc:
        raise LimitExceededError(f"config.{exc.field}", max_intervals, f"config.{exc}") from exc


def space_to_json(space: StateSpace) -> dict[str, Any]:
    """The stored form of a state space."""
    return {
        "frame_period_s": space.frame_period_s,
        "detect_s": space.detect_s,
        "deadline_s": space.deadline_s,
        "n_intervals": space.n_intervals,
        "conflict_state": space.conflict_state,
    }


def space_from_json(data: dict[str, Any]) -> StateSpace:
    """A stored state space."""
    return StateSpace(**data)


def space_of(config: ResolvedStateSpace) -> StateSpace:
    """The StateSpace of a stored config."""
    return space_from_json(config.model_dump(exclude={"sigma_s"}))


def profile_counts(profile: ProfileOut) -> TransitionCounts:
    """A profile's counts: its matrix under its state space (state-0 observations at no
    density; the profile's own p0 model keeps the densities)."""
    return TransitionCounts.from_matrix(space_of(profile.config), profile.transition_counts)


def resolved(space: StateSpace) -> ResolvedStateSpace:
    """The state space as responses show it."""
    return ResolvedStateSpace(sigma_s=space.sigma_s, **space_to_json(space))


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


#: The first byte of a count record in the format below.
COUNT_RECORD_FORMAT = 1
_RECORD_HEADER = 4
_WIDTHS = (1, 2, 4, 8)
#: A nonzero count's byte when the count is this or more: its value is in the wide part.
_ESCAPE = 255


def pack_counts(matrices: NDArray[np.int64]) -> list[bytes]:
    """Count matrices (m x n x n, n = D + 3, counts >= 0) as compact records, one each: a trip's
    stored counts and a drift checkpoint's.

    A record is its header (the format, 1 byte, `COUNT_RECORD_FORMAT`; w, the width in bytes of
    its wide counts, the fewest of 1, 2, 4 or 8 that hold the largest; n, 2 bytes), a bitmap of
    its n^2 cells row by row (1 where the count is not 0; least significant bit first, padded to
    whole bytes), one byte per nonzero count (the count, or 255 for one of 255 or more), then
    the counts of 255 or more in the same order as unsigned little-endian integers of w bytes.
    A trip moves mostly between neighbouring states and its counts but those of free driving
    are small, so a record takes about a byte per nonzero cell where JSON takes two or more per
    cell. Many matrices are packed with array operations (one `np.packbits` for every bitmap),
    as a batch of trips needs."""
    stack = np.asarray(matrices, dtype=np.int64)
    m, n = stack.shape[0], stack.shape[-1]
    if stack.shape != (m, n, n) or n > 0xFFFF or (stack < 0).any():
        raise ValueError(f"counts to pack must be m x n x n, n < 65536, >= 0; got {stack.shape}")
    flat = stack.reshape(m, n * n)
    nonzero = flat != 0
    bitmaps = np.packbits(nonzero, axis=1, bitorder="little")
    narrow = np.minimum(flat, _ESCAPE).astype(np.uint8)
    largest = flat.max(axis=1, initial=0)
    records = []
    for index in range(m):
        width = next(w for w in _WIDTHS if int(largest[index]) < 1 << (8 * w))
        values = flat[index][nonzero[index]]
        records.append(
            bytes((COUNT_RECORD_FORMAT, width))
            + n.to_bytes(2, "little")
            + bitmaps[index].tobytes()
            + narrow[index][nonzero[index]].tobytes()
            + values[values >= _ESCAPE].astype(f"<u{width}").tobytes()
        )
    return records


def unpack_counts(record: bytes, n_states: int) -> NDArray[np.int64]:
    """The n_states x n_states matrix of a record of `pack_counts`; a ValueError if the record
    is not one of that size."""
    if len(record) < _RECORD_HEADER or record[0] != COUNT_RECORD_FORMAT:
        raise ValueError("not a count record")
    width, n = record[1], int.from_bytes(record[2:4], "little")
    narrow_at = _RECORD_HEADER + -(-n * n // 8)
    if width not in _WIDTHS or n != n_states or len(record) < narrow_at:
        raise ValueError(
            f"not a count record of {n_states} x {n_states} counts (its header says {n} x {n})"
        )
    bitmap = np.frombuffer(
        record, dtype=np.uint8, count=narrow_at - _RECORD_HEADER, offset=_RECORD_HEADER
    )
    nonzero = np.unpackbits(bitmap, count=n * n, bitorder="little").astype(np.bool_)
    n_nonzero = int(np.count_nonzero(nonzero))
    wide_at = narrow_at + n_nonzero
    if len(record) < wide_at or (len(record) - wide_at) % width:
        raise ValueError(f"a count record of {n_states} x {n_states} counts is damaged")
    values = np.frombuffer(record, dtype=np.uint8, count=n_nonzero, offset=narrow_at).astype(
        np.int64
    )
    wide = np.frombuffer(record, dtype=f"<u{width}", offset=wide_at)
    escaped = values == _ESCAPE
    if wide.size != np.count_nonzero(escaped) or (width == 8 and (wide >= 2**63).any()):
        raise ValueError(f"a count record of {n_states} x {n_states} counts is damaged")
    values[escaped] = wide
    matrix = np.zeros(n * n, dtype=np.int64)
    matrix[nonzero] = values
    return matrix.reshape(n, n)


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


def p0_model_from(stored: P0ModelOut) -> P0Model:
    """The model's P0Model back from a profile (an infinite intercept is stored as null)."""
    intercept = stored.intercept
    if intercept is None:
        intercept = math.inf if stored.p0_at_reference >= 0.5 else -math.inf
    return P0Model(
        intercept=intercept,
        slope_per_veh_per_km=stored.slope_per_veh_per_km,
        intercept_se=math.nan if stored.intercept_se is None else stored.intercept_se,
        slope_se=math.nan if stored.slope_se is None else stored.slope_se,
        # Profiles fitted before the covariance was recorded read it as 0 (independent
        # estimates), which is what their quotes' bands then assume.
        intercept_slope_cov=(
            (0.0 if stored.slope_identifiable else math.nan)
            if stored.intercept_slope_cov is None
            else stored.intercept_slope_cov
        ),
        slope_identifiable=stored.slope_identifiable,
        n_observations=stored.n_observations,
        reference_density_veh_per_km=(
            math.nan
            if stored.reference_density_veh_per_km is None
            else stored.reference_density_veh_per_km
        ),
    )
