"""Claims experience as CSV (docs/service.md, Priors, calibrations and the quote's basis): one row
per vehicle and period, with a header.

Columns: `vehicle_id`, `period_start`, `period_end` (ISO dates), `exposure_trips` or
`exposure_hours` (one of them per row; both columns may be present, the other left empty),
`claim_count`, and optionally `claim_amounts`, a JSON array in its field (`"[1200.5, 310]"`,
quoted as CSV quotes any field with a comma). The file is UTF-8 (a byte-order mark is
allowed). A bad row is a 422 naming its line (the header is line 1) and its column; nothing is
stored. Rows past the limit are not read: the limit's 422 (`too_many_claim_rows`) comes at the
first of them.
"""

from __future__ import annotations

import csv
import io
from typing import Any

import orjson
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from app.errors import LimitExceededError, unreadable_body
from app.schemas.calibrations import ClaimRow

#: The columns a claims CSV may have; the first four and claim_count are required.
COLUMNS = (
    "vehicle_id",
    "period_start",
    "period_end",
    "exposure_trips",
    "exposure_hours",
    "claim_count",
    "claim_amounts",
)
REQUIRED = ("vehicle_id", "period_start", "period_end", "claim_count")


def _line_error(line: int, column: str, message: str, value: Any = None) -> dict[str, Any]:
    return {
        "type": "value_error",
        "loc": ("body", "rows", line - 2, column),
        "msg": f"line {line}: {message}",
        "input": value,
    }


def too_many_claim_rows(max_rows: int, n_rows: int | None = None) -> LimitExceededError:
    """The limit on a calibration's claim rows, in either form (`n_rows`: how many there were,
    None where they were not all counted)."""
    had = f"more than {max_rows:,}" if n_rows is None else f"{n_rows:,}"
    return LimitExceededError(
        "rows", max_rows, f"rows: the claims have {had} rows; a calibration takes {max_rows:,}"
    )


def read_claim_rows(body: bytes, *, max_rows: int) -> list[ClaimRow]:
    """The claim rows of a CSV body, each validated as a JSON row is; more than `max_rows` is
    `too_many_claim_rows`."""
    try:
        text = body.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise unreadable_body(f"the CSV is not UTF-8 (byte {exc.start})") from exc
    reader = csv.DictReader(io.StringIO(text, newline=""), strict=True)
    header = reader.fieldnames or []
    missing = [name for name in REQUIRED if name not in header]
    unknown = [name for name in header if name not in COLUMNS]
    if missing or unknown or not ({"exposure_trips", "exposure_hours"} & set(header)):
        problems = [f"missing {', '.join(missing)}"] if missing else []
        problems += [f"unknown {', '.join(unknown)}"] if unknown else []
        if not ({"exposure_trips", "exposure_hours"} & set(header)):
            problems.append("no exposure_trips or exposure_hours column")
        raise unreadable_body(
            f"the CSV header ({', '.join(header) or 'empty'}) does not match the claims "
            f"columns: {'; '.join(problems)}"
        )
    rows: list[ClaimRow] = []
    errors: list[dict[str, Any]] = []
    try:
        for n_rows, record in enumerate(reader, start=1):
            if n_rows > max_rows:
                raise too_many_claim_rows(max_rows)
            line = reader.line_num
            if None in record:  # more fields than the header
                errors.append(_line_error(line, header[-1], "more fields than the header"))
                continue
            fields: dict[str, Any] = {
                name: value for name, value in record.items() if value not in (None, "")
            }
            if "claim_amounts" in fields:
                try:
                    fields["claim_amounts"] = orjson.loads(fields["claim_amounts"])
                except orjson.JSONDecodeError:
                    errors.append(
                        _line_error(
                            line,
                            "claim_amounts",
                            "claim_amounts must be a JSON array of amounts",
                            fields["claim_amounts"],
                        )
                    )
                    continue
            try:
                # Strings are read as a form's would be (lax mode: the CSV has no types).
                rows.append(ClaimRow.model_validate(fields))
            except ValidationError as exc:
                for error in exc.errors(include_url=False):
                    column = str(error["loc"][0]) if error["loc"] else "vehicle_id"
                    errors.append(_line_error(line, column, error["msg"], error.get("input")))
    except csv.Error as exc:
        raise unreadable_body(f"the CSV does not parse at line {reader.line_num}: {exc}") from exc
    if errors:
        raise RequestValidationError(errors)
    if not rows:
        raise RequestValidationError([_line_error(2, "vehicle_id", "the CSV has no rows")])
    return rows
