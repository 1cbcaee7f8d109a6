"""Page cursors: what a cursor this service issues is, and reading one back."""

from __future__ import annotations

import re

from app.errors import FieldIssue, InvalidInputError

#: A page cursor as this service issues it: a positive integer (a version or a row id) in
#: ASCII decimal digits, at most 18 of them (an int64 either database takes). `str.isdigit`
#: is not this rule: it takes '¹' (which int() refuses) and '٣' (which int() reads as 3).
CURSOR_PATTERN = r"^[1-9][0-9]{0,17}$"
_CURSOR = re.compile(CURSOR_PATTERN)


def decode_cursor(cursor: str | None) -> int | None:
    """A page cursor: a positive integer position, or None for the first page."""
    if cursor is None:
        return None
    if not _CURSOR.fullmatch(cursor):
        raise InvalidInputError(
            "cursor: not a cursor this service issued",
            [FieldIssue("cursor", "not a cursor this service issued")],
        )
    return int(cursor)
