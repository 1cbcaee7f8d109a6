"""Pages of a listing, newest first: the cursor this service issues, read back and written."""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from typing import TypeVar

from app.errors import FieldIssue, InvalidInputError

Row = TypeVar("Row")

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


def read_page(
    fetch: Callable[[int | None, int], Sequence[Row]],
    position: Callable[[Row], int],
    *,
    limit: int,
    cursor: str | None,
) -> tuple[Sequence[Row], str | None]:
    """A page of `limit` rows after `cursor`, and the next page's cursor (None: the last page).

    `fetch(before, n)` reads up to n rows, newest first, whose `position` (a version or a row
    id) is below `before` (None: from the newest); one more than a page is read to learn
    whether another follows, and the cursor is the position of the page's last row."""
    rows = fetch(decode_cursor(cursor), limit + 1)
    if len(rows) > limit:
        return rows[:limit], str(position(rows[limit - 1]))
    return rows, None
