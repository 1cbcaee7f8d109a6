"""The problem responses every /v1 route documents."""

from __future__ import annotations

from typing import Any

from app.schemas.common import Problem

PROBLEMS: dict[int | str, dict[str, Any]] = {
    status: {"model": Problem, "description": text, "content": {"application/problem+json": {}}}
    for status, text in (
        (401, "Missing or unknown API key."),
        (404, "Not found (or another tenant's)."),
        (409, "Conflicts with stored data."),
        (413, "Body too large."),
        (
            422,
            "Invalid input; `errors` names the fields (a parameter, a header, a body field, or "
            "`body` for a body that is not JSON or not a readable form).",
        ),
    )
}
