"""The ids the service issues for what it stores: a prefix and 32 lowercase hex digits.

The digits are ordered by time, as a UUIDv7's are: 12 of them are the Unix time in milliseconds
and 20 are random (80 bits, so an id is as hard to guess as it needs to be). Rows are then
added at the right-hand end of their id's unique index instead of at random places in it. With
random ids, every quote of a group commit wrote a leaf page of its own, and the warm quote
rate fell by a fifth as the quotes table grew (measured in process: 48% of the no-op rate at
first, 39% after 70,000 quotes; with ordered ids 46% to 48% throughout).
"""

from __future__ import annotations

import secrets
import time

#: What an id's digits are (`new_id` issues them; routes check path segments against it).
ID_DIGITS = "[0-9a-f]{32}"


def new_id(prefix: str) -> str:
    """`prefix`, the time in milliseconds as 12 hex digits, then 20 random hex digits."""
    return f"{prefix}{time.time_ns() // 1_000_000:012x}{secrets.token_hex(10)}"


def id_pattern(prefix: str) -> str:
    """The pattern of the ids `new_id(prefix)` issues."""
    return f"^{prefix}{ID_DIGITS}$"
