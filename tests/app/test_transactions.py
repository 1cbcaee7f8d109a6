"""Transactions end in a request's unit of work, or in one of the modules that
`unit_of_work.OWN_TRANSACTIONS` names with its reason: no other module of app/ commits."""

from __future__ import annotations

import re

from app.api.unit_of_work import OWN_TRANSACTIONS
from tests.app.conftest import ROOT

#: A transaction begun (`sessions.begin()`) or committed (`session.commit()`) in code.
_COMMITS = re.compile(r"\.(begin|commit)\(\)")


def test_only_the_named_modules_commit_outside_a_unit_of_work() -> None:
    committing = set()
    for path in (ROOT / "app").rglob("*.py"):
        if _COMMITS.search(path.read_text(encoding="utf-8")):
            committing.add(".".join(path.relative_to(ROOT).with_suffix("").parts))
    assert committing - {"app.api.unit_of_work"} == set(OWN_TRANSACTIONS)
