"""A tenant's versioned records, priors and calibrations: added, found, listed, activated.

Every record is numbered per tenant and never changes but for its `active` flag, so its
parsed form is memoised by primary key. Adding and activating lock the tenant's row first:
two such writes of one tenant never interleave (its numbering and its one active record).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from operator import attrgetter
from typing import Generic, TypeVar

from sqlalchemy.orm import Session

from app.db import versioned
from app.db.engine import database_of
from app.db.tables import Calibration, Prior
from app.errors import NotFoundError
from app.services.memo import Memo
from app.services.pagination import read_page
from app.services.resource_ids import id_pattern, new_id

Record = TypeVar("Record", Prior, Calibration)
Parsed = TypeVar("Parsed")


class VersionedRecords(Generic[Record, Parsed]):
    """One kind of record: its table, its name in messages, its ids' prefix, and how a row is
    parsed for the memo (`by_pk`)."""

    def __init__(
        self, table: type[Record], kind: str, id_prefix: str, parse: Callable[[Record], Parsed]
    ) -> None:
        self.table: type[Record] = table
        self.kind = kind
        self.id_prefix = id_prefix
        #: What an id of this kind is: the prefix and 32 lowercase hex digits.
        self.id_pattern = id_pattern(id_prefix)
        self._parse: Callable[[Record], Parsed] = parse
        self._parsed: Memo[tuple[str, int], Parsed] = Memo(f"{kind}s")

    def next_record(self, session: Session, tenant_id: int, *, active: bool) -> tuple[str, int]:
        """The id and version of the tenant's next record, its records locked for the rest of
        the transaction; if the new one is to be active, none is any more (`add` it next)."""
        versioned.lock_tenant(session, tenant_id)
        version = versioned.next_version(session, self.table, tenant_id)
        if active:
            versioned.deactivate(session, self.table, tenant_id)
        return new_id(self.id_prefix), version

    def add(self, session: Session, row: Record) -> None:
        """Store the record numbered by `next_record`."""
        session.add(row)
        session.flush()

    def found(self, session: Session, tenant_id: int, public_id: str) -> Record:
        """The tenant's record with this id; a 404 if it has none."""
        row = versioned.get(session, self.table, tenant_id, public_id)
        if row is None:
            raise NotFoundError(f"{self.kind} {public_id!r} not found")
        return row

    def page(
        self, session: Session, tenant_id: int, *, limit: int, cursor: str | None
    ) -> tuple[Sequence[Record], str | None]:
        """A page of the tenant's records, newest first, and the next page's cursor (the
        last version seen)."""
        return read_page(
            lambda before, n: versioned.list_versions(
                session, self.table, tenant_id, before_version=before, limit=n
            ),
            attrgetter("version"),
            limit=limit,
            cursor=cursor,
        )

    def activate(self, session: Session, tenant_id: int, public_id: str) -> Record:
        """Make the record the tenant's active one (the one active before is no longer)."""
        versioned.lock_tenant(session, tenant_id)
        row = self.found(session, tenant_id, public_id)
        versioned.activate(session, row)
        return row

    def deactivate(self, session: Session, tenant_id: int) -> None:
        """None of the tenant's records of this kind is active."""
        versioned.lock_tenant(session, tenant_id)
        versioned.deactivate(session, self.table, tenant_id)

    def by_pk(self, session: Session, pk: int) -> Parsed:
        """The record with this primary key, read and parsed once per process (the caller read
        the key in this transaction)."""

        def read() -> Parsed | None:
            row = versioned.get_by_pk(session, self.table, pk)
            return None if row is None else self._parse(row)

        parsed = self._parsed.found((database_of(session), pk), read)
        if parsed is None:
            raise LookupError(f"no {self.kind} with primary key {pk}")
        return parsed
