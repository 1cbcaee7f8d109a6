"""JSON responses, written once: by the routes, and by the idempotency service that stores and
replays them."""

from __future__ import annotations

import orjson
from pydantic import BaseModel
from starlette.responses import Response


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
