"""JSON responses, written once: the bytes of a model, and the HTTP response of a model, a page
or an answer a service gave."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import orjson
from pydantic import BaseModel
from starlette.responses import Response

from app.schemas.common import Page


def json_bytes(model: BaseModel) -> bytes:
    """A model's JSON (orjson), as every response writes it."""
    return orjson.dumps(model.model_dump(mode="json"))


def json_response(
    model: BaseModel, status_code: int = 200, headers: dict[str, str] | None = None
) -> Response:
    """A model as a JSON response; the route's response_model documents the schema."""
    return Response(
        json_bytes(model), status_code=status_code, media_type="application/json", headers=headers
    )


@dataclass(frozen=True, slots=True)
class Answer:
    """A JSON response as a value: what a service that stores or replays responses returns
    (`services.idempotency`), and the route sends (`answer_response`)."""

    status: int
    body: bytes
    headers: dict[str, str]


def answer_response(answer: Answer) -> Response:
    """The answer as the HTTP response."""
    return Response(
        answer.body,
        status_code=answer.status,
        media_type="application/json",
        headers=answer.headers,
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
