"""Group commit: units that arrive together share a transaction, and a failure in a group
leaves every unit with the result it would have had alone (both databases)."""

from __future__ import annotations

import asyncio
import secrets
import subprocess
import sys
import time
from collections.abc import Callable, Iterator

import pytest
from sqlalchemy import Column, Integer, MetaData, String, Table, func, insert, select, text
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from app.db.engine import make_engine, make_session_factory, make_write_engine
from app.services.group_commit import GroupCommit, Refused
from tests.app.conftest import ROOT


def scratch_table(url: str) -> Iterator[tuple[sessionmaker[Session], Table]]:
    """A write session factory and a throw-away table (name unique: value) on the database."""
    engine = make_engine(url)
    table = Table(
        f"group_commit_{secrets.token_hex(4)}",
        MetaData(),
        Column("id", Integer, primary_key=True),
        Column("name", String(40), unique=True, nullable=False),
    )
    table.create(engine)
    try:
        yield make_session_factory(make_write_engine(engine)), table
    finally:
        table.drop(engine)
        engine.dispose()


@pytest.fixture
def scratch(database_url: str) -> Iterator[tuple[sessionmaker[Session], Table]]:
    yield from scratch_table(database_url)


@pytest.fixture
def pg_scratch(postgres_url: str) -> Iterator[tuple[sessionmaker[Session], Table]]:
    yield from scratch_table(postgres_url)


def names(sessions: sessionmaker[Session], table: Table) -> list[str]:
    with sessions() as session:
        return sorted(session.scalars(select(table.c.name)))


def adder(table: Table, name: str, *, fail: bool = False) -> Callable[[Session], str]:
    """A unit that inserts `name`, then raises if asked: its insert must not survive."""

    def unit(session: Session) -> str:
        session.execute(insert(table).values(name=name))
        if fail:
            raise ValueError(f"{name} refused")
        return name

    return unit


def test_units_that_arrive_together_share_one_transaction(
    scratch: tuple[sessionmaker[Session], Table],
) -> None:
    sessions, table = scratch
    commits = GroupCommit(sessions)

    async def main() -> list[str]:
        futures = [commits.submit(adder(table, f"n{i}")) for i in range(5)]
        return list(await asyncio.gather(*futures))

    assert asyncio.run(main()) == [f"n{i}" for i in range(5)]
    assert (commits.groups, commits.units) == (1, 5)
    assert names(sessions, table) == [f"n{i}" for i in range(5)]


def test_a_failing_unit_gets_its_error_and_its_neighbours_are_stored(
    scratch: tuple[sessionmaker[Session], Table],
) -> None:
    sessions, table = scratch
    commits = GroupCommit(sessions)

    async def main() -> list[object]:
        futures = [
            commits.submit(adder(table, "a")),
            commits.submit(adder(table, "b", fail=True)),
            commits.submit(adder(table, "c")),
        ]
        return list(await asyncio.gather(*futures, return_exceptions=True))

    a, b, c = asyncio.run(main())
    assert (a, c) == ("a", "c")
    assert isinstance(b, ValueError)
    assert str(b) == "b refused"
    assert names(sessions, table) == ["a", "c"]  # b's own insert was rolled back


def test_a_database_error_fails_only_its_unit(
    scratch: tuple[sessionmaker[Session], Table],
) -> None:
    """The second "x" violates the unique name: on PostgreSQL that aborts the whole shared
    transaction, so the group must be rerun unit by unit."""
    sessions, table = scratch
    commits = GroupCommit(sessions)

    async def main() -> list[object]:
        futures = [commits.submit(adder(table, name)) for name in ("x", "y", "x", "z")]
        return list(await asyncio.gather(*futures, return_exceptions=True))

    results = asyncio.run(main())
    assert results[:2] == ["x", "y"]
    assert results[3] == "z"
    assert isinstance(results[2], IntegrityError)
    assert names(sessions, table) == ["x", "y", "z"]


def test_before_commit_runs_once_per_transaction_and_can_fail_the_group(
    scratch: tuple[sessionmaker[Session], Table],
) -> None:
    sessions, table = scratch
    calls: list[int] = []

    def before_commit(session: Session) -> None:
        calls.append(int(session.scalar(select(func.count()).select_from(table)) or 0))
        if len(calls) == 1:
            raise RuntimeError("the first commit fails")

    commits = GroupCommit(sessions, before_commit=before_commit)

    async def main() -> list[str]:
        return list(await asyncio.gather(*(commits.submit(adder(table, n)) for n in "pq")))

    assert asyncio.run(main()) == ["p", "q"]
    # Once for the group (which fails, so nothing of it stays), then once for each unit alone.
    assert calls == [2, 1, 2]
    assert names(sessions, table) == ["p", "q"]


def test_groups_are_capped_and_later_arrivals_form_a_new_group(
    scratch: tuple[sessionmaker[Session], Table],
) -> None:
    sessions, table = scratch
    commits = GroupCommit(sessions, max_group=3)

    async def main() -> None:
        await asyncio.gather(*(commits.submit(adder(table, f"m{i}")) for i in range(7)))
        await commits.submit(adder(table, "late"))

    asyncio.run(main())
    assert (commits.groups, commits.units) == (4, 8)  # 3 + 3 + 1, then 1
    assert len(names(sessions, table)) == 8


def test_a_cancelled_request_is_not_run(scratch: tuple[sessionmaker[Session], Table]) -> None:
    sessions, table = scratch
    commits = GroupCommit(sessions)

    async def main() -> None:
        gone = commits.submit(adder(table, "gone"))
        kept = commits.submit(adder(table, "kept"))
        gone.cancel()
        await kept

    asyncio.run(main())
    assert names(sessions, table) == ["kept"]
    assert commits.units == 1


def test_prepare_gets_the_needs_of_each_transactions_units(
    scratch: tuple[sessionmaker[Session], Table],
) -> None:
    sessions, table = scratch
    prepared: list[list[object]] = []
    commits = GroupCommit(sessions, prepare=lambda _, needs: prepared.append(needs))

    async def main() -> list[object]:
        futures = [
            commits.submit(adder(table, "r"), needs="r"),
            commits.submit(adder(table, "s", fail=True), needs="s"),
            commits.submit(adder(table, "t")),  # needs nothing
        ]
        return list(await asyncio.gather(*futures, return_exceptions=True))

    results = asyncio.run(main())
    assert results[0] == "r"
    assert results[2] == "t"
    # The group (which fails on "s"), then each unit alone with only its own needs.
    assert prepared == [["r", "s"], ["r"], ["s"], []]
    assert names(sessions, table) == ["r", "t"]


def test_a_refused_unit_gets_its_error_without_rerunning_its_group(
    scratch: tuple[sessionmaker[Session], Table],
) -> None:
    sessions, table = scratch
    transactions: list[object] = []
    commits = GroupCommit(sessions, prepare=lambda _, needs: transactions.append(needs))

    def refuse(_: Session) -> Refused:
        return Refused(LookupError("no such vehicle"))

    async def main() -> list[object]:
        futures = [
            commits.submit(adder(table, "u")),
            commits.submit(refuse),
            commits.submit(adder(table, "w")),
        ]
        return list(await asyncio.gather(*futures, return_exceptions=True))

    results = asyncio.run(main())
    assert results[0] == "u"
    assert results[2] == "w"
    assert isinstance(results[1], LookupError)
    assert len(transactions) == 1  # one transaction: nobody was rerun
    assert names(sessions, table) == ["u", "w"]


def test_two_processes_grouping_the_same_keys_in_opposite_order_do_not_deadlock(
    postgres_url: str, pg_scratch: tuple[sessionmaker[Session], Table]
) -> None:
    """Two workers whose groups insert the same unique keys in opposite orders: each group
    runs its units in the order of their `order` key, so both take the keys' index locks in
    one order and one waits for the other instead of deadlocking (PostgreSQL counts every
    deadlock it breaks in pg_stat_database). The loser's units rerun alone and are refused.
    PostgreSQL only: SQLite has one writer at a time, so no lock order to get wrong."""
    sessions, table = pg_scratch
    names_ = [f"key-{i}" for i in range(4)]

    def deadlocks() -> int:
        with sessions() as session:
            found = session.scalar(
                text("SELECT deadlocks FROM pg_stat_database WHERE datname = current_database()")
            )
            return int(found or 0)

    before = deadlocks()
    start_at = time.time() + 3  # both have imported the app by then
    peers = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tests.app.group_commit_peer",
                postgres_url,
                table.name,
                str(start_at),
                *order,
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            text=True,
        )
        for order in (names_, names_[::-1])
    ]
    outcomes = [peer.communicate(timeout=60)[0].split() for peer in peers]
    assert [peer.returncode for peer in peers] == [0, 0]
    assert deadlocks() == before
    assert names(sessions, table) == names_  # each once
    # One process stored all four; the other's units, run alone, met them and were refused.
    results = sorted(tuple(outcome[1::2]) for outcome in outcomes)
    assert results == [("IntegrityError",) * 4, ("str",) * 4]
