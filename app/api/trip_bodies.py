"""Trip bodies decoded with orjson and numpy, column by column (the TripRequest schema
documents them), and counted where the route sends them (the CPU pool's process for a large one).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import orjson
from fastapi.exceptions import RequestValidationError
from numpy.typing import NDArray
from pydantic import ValidationError

from app.errors import FieldIssue, InvalidInputError, LimitExceededError, unreadable_body
from app.schemas.trips import ColumnarFrames, FrameRow, TripFields
from app.services.ingest import CountedTrip, DecodedTrip, count_decoded
from models import StateSpace

COLUMNS = tuple(ColumnarFrames.model_fields)
#: Columns that may hold null (no leader, not approaching, unknown density).
NULLABLE = frozenset(COLUMNS) - {"t_s", "x_follow_m", "v_follow_mps"}
_NUMBER_TYPES = frozenset({float, int})
_NUMBER_OR_NULL_TYPES = frozenset({float, int, type(None)})


def count_trip_body(
    body: bytes, space: StateSpace, *, max_frames: int, density_bin_veh_per_km: float
) -> CountedTrip:
    """Decode a trip body and count it under `space`, its densities binned to
    `density_bin_veh_per_km`. It touches no database, so that a large trip can be counted in
    another process (`services.cpu_pool`)."""
    return count_decoded(
        decode_trip(body, max_frames=max_frames),
        space,
        density_bin_veh_per_km=density_bin_veh_per_km,
    )


def decode_trip(body: bytes, *, max_frames: int) -> DecodedTrip:
    """Parse and validate a trip body (the TripRequest schema) with orjson and numpy.

    Columnar frames skip per-element pydantic validation, which took longer than the rest of
    the request: each column is type-checked in one pass and converted to float64 in another.
    Row frames are validated row by row. The number of frames is checked against `max_frames`
    first, before any frame is validated; a trip has at least one.
    """
    try:
        document = orjson.loads(body)
    except orjson.JSONDecodeError as exc:
        raise unreadable_body(f"Invalid JSON: {exc}") from exc
    if not isinstance(document, dict):
        raise RequestValidationError(
            [{"type": "dict_type", "loc": ("body",), "msg": "Input should be an object"}]
        )
    if "frames" not in document:
        raise InvalidInputError("frames: required", [FieldIssue("frames", "required")])
    frames = document.pop("frames")
    _require_frames_within(frames, max_frames)
    try:
        fields = TripFields.model_validate(document)
    except ValidationError as exc:
        raise RequestValidationError(exc.errors(include_url=False)) from exc
    if isinstance(frames, dict):
        columns = _decode_columns(frames)
    elif isinstance(frames, list):
        columns = _decode_rows(frames)
    else:
        raise InvalidInputError(
            "frames: must be an object of columns or a list of rows",
            [FieldIssue("frames", "must be an object of columns or a list of rows")],
        )
    if columns["t_s"].size == 0:
        raise InvalidInputError(
            "frames.t_s: a trip needs at least one frame",
            [FieldIssue("frames.t_s", f"needs 1 to {max_frames} frames")],
        )
    return DecodedTrip(fields, columns)


def _require_frames_within(frames: object, max_frames: int) -> None:
    """A trip of more than `max_frames` frames (by its rows, or its longest column) is refused
    before any of them is validated."""
    if isinstance(frames, list):
        n_frames = len(frames)
    elif isinstance(frames, dict):
        n_frames = max((len(v) for v in frames.values() if isinstance(v, list)), default=0)
    else:
        return
    if n_frames > max_frames:
        raise LimitExceededError(
            "frames",
            max_frames,
            f"frames: the trip has {n_frames} frames; the service takes at most {max_frames}",
        )


def _decode_columns(frames: dict[str, Any]) -> dict[str, NDArray[np.float64]]:
    columns = {}
    for name, values in frames.items():
        field = f"frames.{name}"
        if name not in COLUMNS:
            raise InvalidInputError(
                f"{field}: unknown column", [FieldIssue(field, f"unknown column; known: {COLUMNS}")]
            )
        if values is None:
            continue
        if not isinstance(values, list):
            raise InvalidInputError(
                f"{field}: must be a list", [FieldIssue(field, "must be a list")]
            )
        allowed = _NUMBER_OR_NULL_TYPES if name in NULLABLE else _NUMBER_TYPES
        if not set(map(type, values)) <= allowed:
            index = next(i for i, v in enumerate(values) if type(v) not in allowed)
            what = "a number or null" if name in NULLABLE else "a number"
            raise InvalidInputError(
                f"{field}[{index}]: must be {what}", [FieldIssue(field, f"must be {what}", index)]
            )
        columns[name] = np.array(values, dtype=np.float64)
    if "t_s" not in columns:
        raise InvalidInputError("frames.t_s: required", [FieldIssue("frames.t_s", "required")])
    return columns


def _decode_rows(rows: list[Any]) -> dict[str, NDArray[np.float64]]:
    parsed = []
    for index, row in enumerate(rows):
        try:
            parsed.append(FrameRow.model_validate(row))
        except ValidationError as exc:
            error = exc.errors(include_url=False)[0]
            field = ".".join(str(p) for p in error["loc"])
            raise InvalidInputError(
                f"frames[{index}].{field}: {error['msg']}",
                [FieldIssue(f"frames[{index}].{field}", error["msg"])],
            ) from exc
    present = set().union(*(row.model_fields_set for row in parsed)) if parsed else {"t_s"}
    return {
        name: np.array([getattr(row, name) for row in parsed], dtype=np.float64)
        for name in COLUMNS
        if name in present
    }
