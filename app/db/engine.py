"""Engine and session factory for SQLite (embedded default) and PostgreSQL.

On SQLite every writing transaction begins with BEGIN IMMEDIATE: it takes the database's single
write lock up front, so concurrent read-modify-write requests queue (up to the busy timeout)
instead of failing or losing an update. Reads begin DEFERRED and, with WAL journaling, proceed
meanwhile. On PostgreSQL,
writers lock the vehicle row (SELECT ... FOR UPDATE) instead.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import URL, make_url
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import StaticPool


def normalise_url(url: str) -> str:
    """postgresql:// and postgres:// mean psycopg 3."""
    parsed = make_url(url)
    if parsed.drivername in ("postgresql", "postgres"):
        parsed = parsed.set(drivername="postgresql+psycopg")
    return parsed.render_as_string(hide_password=False)


#: Log pages past which a connection with background checkpoints checkpoints in its commit
#: after all (SQLite's default is 1,000): only if the checkpointing thread has stopped.
SAFETY_NET_CHECKPOINT_PAGES = 10_000

#: Execution option naming how a SQLite transaction begins (DEFERRED or IMMEDIATE).
SQLITE_BEGIN = "riskpricing_sqlite_begin"


def sqlite_file(url: URL) -> str | None:
    """The file of a SQLite URL, or None for another backend or SQLite in memory."""
    if url.get_backend_name() != "sqlite" or url.database in (None, "", ":memory:"):
        return None
    return url.database


def make_engine(
    url: str, *, sqlite_busy_timeout_s: float = 30.0, background_checkpoints: bool = False
) -> Engine:
    """An engine for `url` with the per-backend settings described above. With
    `background_checkpoints` a SQLite file's connections checkpoint its log themselves only
    past `SAFETY_NET_CHECKPOINT_PAGES`: the caller runs `wal_checkpoints.WalCheckpointer`
    beside them."""
    url = normalise_url(url)
    parsed = make_url(url)
    if parsed.get_backend_name() != "sqlite":
        return create_engine(
            url, pool_pre_ping=True, pool_size=10, max_overflow=20, json_serializer=_strict_json
        )
    in_memory = sqlite_file(parsed) is None
    kwargs: dict[str, Any] = {
        "connect_args": {"check_same_thread": False, "timeout": sqlite_busy_timeout_s},
        "json_serializer": _strict_json,
    }
    if in_memory:
        kwargs["poolclass"] = StaticPool
    engine = create_engine(url, **kwargs)

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # Let SQLAlchemy, not the sqlite3 module, decide when transactions begin.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        if not in_memory:
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA synchronous=NORMAL")
            if background_checkpoints:
                cursor.execute(f"PRAGMA wal_autocheckpoint={SAFETY_NET_CHECKPOINT_PAGES}")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute(f"PRAGMA busy_timeout={int(sqlite_busy_timeout_s * 1000)}")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection: Any) -> None:
        mode = connection.get_execution_options().get(SQLITE_BEGIN, "DEFERRED")
        connection.exec_driver_sql(f"BEGIN {mode}")

    return engine


@dataclass(frozen=True, slots=True)
class SerializedJSON:
    """A JSON column's value its writer has serialised already (and checked with
    `strict_json`): stored as it is, not serialised again. The issued quotes' bodies are (their
    response's bytes: `services.quote_bodies`)."""

    text: str


def strict_json(value: Any) -> str:
    """JSON columns refuse NaN and infinity on every backend (SQLite would store them)."""
    return json.dumps(value, allow_nan=False, separators=(",", ":"))


def _strict_json(value: Any) -> str:
    """The JSON columns' serialiser: `strict_json`, but for a value serialised already."""
    return value.text if isinstance(value, SerializedJSON) else strict_json(value)


_DATABASE = "riskpricing.database"


def database_of(session: Session) -> str:
    """The database the session is bound to, as the process's caches of parsed rows name it
    (its URL, password hidden). Rendering a URL costs 3 us, so a session does it once."""
    name: str | None = session.info.get(_DATABASE)
    if name is None:
        name = session.info[_DATABASE] = str(session.get_bind().engine.url)
    return name


def make_write_engine(engine: Engine) -> Engine:
    """The same engine (and pool) whose SQLite transactions take the write lock up front."""
    return engine.execution_options(**{SQLITE_BEGIN: "IMMEDIATE"})


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    """Sessions that keep loaded objects usable after commit."""
    return sessionmaker(engine, expire_on_commit=False)
