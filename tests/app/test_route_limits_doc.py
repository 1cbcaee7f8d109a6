"""docs/service.md's "Limits by route" table covers the API: every OpenAPI operation has one row,
the table has no row for an operation that does not exist, every setting it names is a setting,
and every operation that takes a body names the body limit that bounds it."""

from __future__ import annotations

import re

from app.config import Settings
from app.main import create_app
from tests.app.conftest import ROOT

ROW = re.compile(r"^\| `(GET|POST|PUT|PATCH|DELETE) (/[^`]*)` \| (.+) \| (.+) \|$")
SETTING = re.compile(r"`RISKPRICING_([A-Z0-9_]+)`")
BODY_LIMITS = {"MAX_BODY_BYTES", "MAX_BATCH_BYTES"}


def table_rows() -> dict[str, str]:
    """The table's rows: "METHOD /path" -> what bounds it (its last two cells)."""
    text = (ROOT / "docs" / "service.md").read_text(encoding="utf-8")
    section = text.split("### Limits by route\n", 1)[1].split("\n### ", 1)[0]
    rows: dict[str, str] = {}
    for line in section.splitlines():
        if (match := ROW.match(line)) is not None:
            operation = f"{match[1]} {match[2]}"
            assert operation not in rows, f"{operation} has two rows"
            rows[operation] = f"{match[3]} | {match[4]}"
    return rows


def openapi_operations() -> dict[str, bool]:
    """Every operation of the app's OpenAPI document -> whether it takes a request body."""
    document = create_app().openapi()
    return {
        f"{method.upper()} {path}": "requestBody" in operation
        for path, operations in document["paths"].items()
        for method, operation in operations.items()
    }


def test_every_operation_has_one_row_and_every_row_is_an_operation() -> None:
    assert sorted(table_rows()) == sorted(openapi_operations())


def test_every_setting_the_table_names_is_a_setting() -> None:
    settings = {name.upper() for name in Settings.model_fields}
    named = {name for bounds in table_rows().values() for name in SETTING.findall(bounds)}
    assert named, "the table names no setting"
    assert named <= settings, sorted(named - settings)


def test_every_operation_with_a_body_names_its_body_limit() -> None:
    rows = table_rows()
    with_body = [operation for operation, has_body in openapi_operations().items() if has_body]
    assert with_body
    for operation in with_body:
        assert BODY_LIMITS & set(SETTING.findall(rows[operation])), operation
