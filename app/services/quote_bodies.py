"""The JSON of issued quotes, serialised once per priced quote.

An issued quote is its priced figures (`quote_pricing.compute_quote`, memoised as this body) and
what each issue has of its own: its id and its time. `QuoteBody.of` dumps the figures once, as
bytes on either side of the time; `issue` joins them with an issue's time and id (`preview`, a
dry run's, with its time alone), which costs a warm quote far less than a `QuoteOut` per issue
would (docs/service.md, Caches), and the memo holds a few kilobytes of bytes rather than a tree
of the figures' objects. Those bytes are the response, the Idempotency-Key record's body and the
stored row (`db.engine.SerializedJSON`), and they are byte for byte what `json_response` writes
for the `QuoteOut` or the `QuotePreview` (tests/app/test_quote_bodies.py checks it).

The dump is checked for NaN and infinity when it is made, as JSON columns check what they store
(`db.engine.strict_json`); what an issue adds is two strings.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import orjson
from pydantic import TypeAdapter

from app.db.engine import strict_json
from app.schemas.quotes import QuotePreview
from app.services.listing_columns import quote_columns

#: created_at as `QuotePreview` serialises it.
_CREATED_AT: TypeAdapter[datetime] = TypeAdapter(datetime)


#: What stands for created_at while the figures are dumped: a string no figure holds (it is
#: made anew per process), so the dump splits around it exactly once.
_CREATED_AT_MARK = orjson.dumps(f"created-at-{uuid.uuid4().hex}")


@dataclass(frozen=True, slots=True)
class QuoteBody:
    """A priced quote's figures, dumped to JSON around its time, and those of them a quote
    row keeps in columns of their own."""

    before_created_at: bytes
    """The dump of `QuotePreview.model_dump(mode="json")` up to created_at's value."""
    after_created_at: bytes
    """The rest of it, without its closing brace (quote_id follows)."""
    profile_version: int | None
    model_version: str
    listing: dict[str, Any]
    """Its listing columns (`listing_columns.quote_columns`): basis, frequency, pricing_basis."""

    @classmethod
    def of(cls, preview: QuotePreview) -> QuoteBody:
        """The preview's body (a ValueError if a figure is NaN or infinite)."""
        figures = preview.model_dump(mode="json")
        strict_json(figures)
        figures["created_at"] = orjson.Fragment(_CREATED_AT_MARK)
        before, after = orjson.dumps(figures).split(_CREATED_AT_MARK)
        listing = quote_columns(figures)
        return cls(before, after[:-1], preview.profile_version, preview.model_version, listing)

    def preview(self, created_at: datetime) -> bytes:
        """The JSON of the `QuotePreview` priced at `created_at` (a dry run's answer), as
        orjson writes that object."""
        return b"".join((self.before_created_at, _created(created_at), self.after_created_at, b"}"))

    def issue(self, quote_id: str, created_at: datetime) -> bytes:
        """The JSON of the `QuoteOut` issued as `quote_id` at `created_at` (its fields are
        the preview's, in order, then quote_id), as orjson writes that object."""
        return b"".join(
            (
                self.before_created_at,
                _created(created_at),
                self.after_created_at,
                b',"quote_id":',
                orjson.dumps(quote_id),
                b"}",
            )
        )


def _created(created_at: datetime) -> bytes:
    return orjson.dumps(_CREATED_AT.dump_python(created_at, mode="json"))
