"""One process of the two-process group-commit test (tests/app/test_group_commit.py).

`python -m tests.app.group_commit_peer URL TABLE START_AT NAME...` waits until the wall-clock
time START_AT, then submits one unit per NAME, in the order given, to one group of a
GroupCommit on URL. Each unit inserts its name into TABLE (unique names) and sleeps a little,
so that a second process running the same names in the opposite order interleaves with it.
Prints each unit's outcome, one per line.
"""

from __future__ import annotations

import asyncio
import sys
import time
from collections.abc import Callable

from sqlalchemy import Column, Integer, MetaData, String, Table, insert
from sqlalchemy.orm import Session

from app.db.engine import make_engine, make_session_factory, make_write_engine
from app.services.group_commit import GroupCommit


def main(url: str, table_name: str, start_at: float, names: list[str]) -> None:
    table = Table(
        table_name,
        MetaData(),
        Column("id", Integer, primary_key=True),
        Column("name", String(40), unique=True, nullable=False),
    )
    engine = make_engine(url)
    commits = GroupCommit(make_session_factory(make_write_engine(engine)))

    def adder(name: str) -> Callable[[Session], str]:
        def unit(session: Session) -> str:
            session.execute(insert(table).values(name=name))
            time.sleep(0.2)  # the other process inserts its next name meanwhile
            return name

        return unit

    async def run() -> list[object]:
        futures = [commits.submit(adder(name), order=name) for name in names]
        return list(await asyncio.gather(*futures, return_exceptions=True))

    time.sleep(max(0.0, start_at - time.time()))
    for name, outcome in zip(names, asyncio.run(run()), strict=True):
        print(name, type(outcome).__name__, flush=True)
    engine.dispose()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4:])
