"""docs/service.md's table of settings and limits is the settings class's: every setting is
listed, with its default, and the table lists nothing else."""

from __future__ import annotations

import re

from app.config import Settings
from tests.app.conftest import ROOT

ROW = re.compile(r"^\| `RISKPRICING_([A-Z0-9_]+)` \| `([^`]*)` \| (.+) \|$")


def documented_default(value: object) -> str:
    """A default as the table writes it: integers with thousands separators."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, int):
        return f"{value:,}"
    return "unset" if value is None else str(value)


def test_every_setting_is_in_the_docs_table_with_its_default() -> None:
    text = (ROOT / "docs" / "service.md").read_text(encoding="utf-8")
    section = text.split("## Settings and limits\n", 1)[1].split("\n## ", 1)[0]
    documented = {
        match[1].lower(): match[2]
        for line in section.splitlines()
        if (match := ROW.match(line)) is not None
    }
    expected = {
        name: documented_default(field.default) for name, field in Settings.model_fields.items()
    }
    assert documented == expected
