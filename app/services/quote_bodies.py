"""The JSON of issued quotes, serialised once per priced quote.

An issued quote is its priced figures (`quote_pricing.compute_quote`, memoised) and what each
issue has of its own: its id and its time. `QuoteBody.of` dumps the figures once; `issue` adds
an issue's id and time to that dump and writes it with orjson, which costs a warm quote far less
than a `QuoteOut` per issue would (docs/service.md, Caches). Those bytes are the response, the
Idempotency-Key record's body and the stored row (`db.engine.SerializedJSON`), and they are
byte for byte what `json_response` writes for the `QuoteOut` (tests/app/test_quote_bodies.py
checks it).

The dump is checked for NaN and infinity when it is made, as JSON columns check what they store
(`db.engine.strict_json`); what an issue adds is two strings.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any

import orjson
from pydantic import TypeAdapter

from app.db.engine import strict_json
from app.schemas.quotes import QuotePreview

#: created_at as `QuotePreview` serialises it.
_CREATED_AT: TypeAdapter[datetime] = TypeAdapter(datetime)


@dataclass(frozen=True, slots=True)
class QuoteBody:
    """A priced quote's figures, dumped for JSON, and the two of them a quote row keeps in
    columns of their own."""

    figures: dict[str, Any]
    """`QuotePreview.model_dump(mode="json")`, shared by every issue: never changed."""
    profile_version: int | None
    model_version: str

    @classmethod
    def of(cls, preview: QuotePreview) -> QuoteBody:
        """The preview's body (a ValueError if a figure is NaN or infinite)."""
        figures = preview.model_dump(mode="json")
        strict_json(figures)
        return cls(figures, preview.profile_version, preview.model_version)

    def issue(self, quote_id: str, created_at: datetime) -> bytes:
        """The JSON of the `QuoteOut` issued as `quote_id` at `created_at` (its fields are
        the preview's, in order, then quote_id)."""
        created = _CREATED_AT.dump_python(created_at, mode="json")
        return orjson.dumps({**self.figures, "created_at": created, "quote_id": quote_id})
