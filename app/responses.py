"""JSON responses, written once: by the routes, and by the idempotency service that stores and
replays them."""

from __future__ import annotations

from typing import Any

import orjson
from pydantic import BaseModel
from starlette.responses import Response

from app.schemas.common import Page


def json_response(
    model: BaseModel, status_code: int = 200, headers: dict[str, str] | None = None
) -> Response:
    """A model as a JSON response (orjson); the route's response_model documents the schema."""
    return Response(
        orjson.dumps(model.model_dump(mode="json")),
        status_code=status_code,
        media_type="application/json",
        headers=headers,
    )


def page_response(page: Page[Any]) -> Response:
    """A page as a JSON response, written an item at a time: one dump of a page of 200 large
    items is a single call of tens of milliseconds, which holds the GIL, and so the event loop
    of a route that writes it in a thread (`unit_of_work.read_in_a_thread`), for all of it."""
    items = b",".join(orjson.dumps(item.model_dump(mode="json")) for item in page.items)
    cursor = orjson.dumps(page.next_cursor)
    return Response(
        b'{"items":[' + items + b'],"next_cursor":' + cursor + b"}",
        media_type="application/json",
    )
