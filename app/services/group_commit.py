"""Group commit: units of work that arrive together share one transaction.

A quote costs little to compute; most of what it costs on one worker is the transaction around
its one INSERT (BEGIN, COMMIT and the session's bookkeeping). Requests that reach the event loop
in the same turn are therefore queued here and run, one after another, in one session that
commits once. Each request still gets its answer only after that commit, so a client never sees
a success whose data was not stored, and under light load a group is one request and nothing
waits.

A unit that fails before it has written anything returns `Refused(error)`: that request gets
the error and the group goes on. If anything else fails (a unit raises, or the commit does),
the group is rolled back and each unit is run again alone, in a transaction of its own. A unit
therefore never has to undo its own writes when it raises, a failing request cannot take its
neighbours' quotes with it, and the result is the same as if every request had had its own
transaction. Units must be pure functions of the database: they may run twice, and only the
run that committed is answered.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from sqlalchemy.orm import Session, sessionmaker

log = logging.getLogger(__name__)

T = TypeVar("T")

#: A unit of work: reads and writes through the session it is given, never commits.
Unit = Callable[[Session], Any]


@dataclass(frozen=True, slots=True)
class Refused:
    """What a unit returns, instead of raising, when it fails before writing anything: the
    error is its request's answer and the group commits without it (no rollback, no reruns,
    so a stream of bad requests cannot slow its neighbours down)."""

    error: Exception


def _order(entry: tuple[str, Unit, Any, asyncio.Future[Any]]) -> str:
    return entry[0]


def _answer(future: asyncio.Future[Any], result: Any) -> None:
    if future.done():  # the request went away
        return
    if isinstance(result, Refused):
        future.set_exception(result.error)
    else:
        future.set_result(result)


class GroupCommit:
    """Run submitted units of work in shared transactions (see the module docstring).

    It lives on one event loop, and the units run on the loop's thread, like the service's
    other handlers: sequentially, so a group needs no locking of its own.

    Two hooks run once per transaction. `prepare(session, needs)`, before the units, gets what
    they declared they will read (`submit(unit, needs=...)`), so that it can read it for all of
    them with one query; `before_commit(session)`, after the units, sends the writes they
    queued (one executemany instead of one INSERT each).
    """

    def __init__(
        self,
        sessions: sessionmaker[Session],
        *,
        prepare: Callable[[Session, list[Any]], None] | None = None,
        before_commit: Callable[[Session], None] | None = None,
        max_group: int = 64,
    ) -> None:
        self._sessions = sessions
        self._prepare = prepare
        self._before_commit = before_commit
        self.max_group = max_group
        self._pending: list[tuple[str, Unit, Any, asyncio.Future[Any]]] = []
        self._scheduled = False
        #: How many groups ran and how many units they held (for benchmarks and tests).
        self.groups = 0
        self.units = 0

    def submit(
        self, unit: Callable[[Session], T | Refused], *, needs: Any = None, order: str = ""
    ) -> asyncio.Future[T]:
        """Queue a unit; the future has its result once the transaction that ran it committed
        (or its exception, from a run of it alone). `needs` is handed to `prepare`; `order`
        names what the unit locks (the key of the row it inserts, say): see `_flush`."""
        loop = asyncio.get_running_loop()
        future: asyncio.Future[T] = loop.create_future()
        self._pending.append((order, unit, needs, future))
        if not self._scheduled:
            # After the callbacks already queued: requests that arrived in this turn of the
            # loop submit theirs first and join the group.
            loop.call_soon(self._flush)
            self._scheduled = True
        return future

    def _flush(self) -> None:
        group, self._pending = self._pending[: self.max_group], self._pending[self.max_group :]
        if self._pending:
            asyncio.get_running_loop().call_soon(self._flush)
        else:
            self._scheduled = False
        # A group runs its units in the order of what they lock, so that two processes whose
        # groups insert the same unique keys (Idempotency-Keys) lock them in one order: one
        # waits for the other instead of deadlocking (PostgreSQL would break the deadlock
        # after a second, failing one group). The sort is stable: unkeyed units keep theirs.
        live = [entry[1:] for entry in sorted(group, key=_order) if not entry[3].cancelled()]
        if not live:
            return
        self.groups += 1
        self.units += len(live)
        if len(live) > 1:
            try:
                results = self._run_together([(unit, needs) for unit, needs, _ in live])
            except Exception:
                log.debug("group of %d failed; running its units alone", len(live), exc_info=True)
            else:
                for (_, _, future), result in zip(live, results, strict=True):
                    _answer(future, result)
                return
        for unit, needs, future in live:
            try:
                result = self._run_together([(unit, needs)])[0]
            except Exception as exc:
                result = Refused(exc)
            _answer(future, result)

    def _run_together(self, units: list[tuple[Unit, Any]]) -> list[Any]:
        """Run the units in one transaction and commit; roll back if any of them raises."""
        session = self._sessions()
        try:
            if self._prepare is not None:
                self._prepare(session, [needs for _, needs in units if needs is not None])
            results = [unit(session) for unit, _ in units]
            if self._before_commit is not None:
                self._before_commit(session)
            session.commit()
            return results
        except BaseException:
            session.rollback()
            raise
        finally:
            session.close()
