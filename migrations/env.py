"""Alembic environment: the URL comes from the service settings unless the caller set one."""

from __future__ import annotations

from alembic import context
from sqlalchemy import text

from app.config import get_settings
from app.db import tables as _tables  # noqa: F401 - registers the tables
from app.db.base import Base
from app.db.engine import make_engine

#: Any constant; serialises concurrent migrations of one PostgreSQL database.
_ADVISORY_LOCK_ID = 7_302_118


def run_migrations_online() -> None:
    config = context.config
    url = config.get_main_option("sqlalchemy.url") or get_settings().database_url
    engine = make_engine(url)
    with engine.connect() as connection:
        sqlite = connection.dialect.name == "sqlite"
        if connection.dialect.name == "postgresql":
            connection.execute(text("SELECT pg_advisory_lock(:id)"), {"id": _ADVISORY_LOCK_ID})
            connection.commit()
        if sqlite:
            # Batch mode rebuilds a table (copy, drop, rename); with foreign keys on, dropping
            # a parent such as `tenants` would cascade into every child row. SQLite ignores
            # this pragma inside a transaction, so it goes to the driver's connection before
            # SQLAlchemy begins one; the check below puts back the guarantee the pragma gave.
            driver = connection.connection.driver_connection
            assert driver is not None  # a live connection
            driver.execute("PRAGMA foreign_keys=OFF")
        try:
            context.configure(
                connection=connection,
                target_metadata=Base.metadata,
                compare_type=True,
                render_as_batch=sqlite,
            )
            with context.begin_transaction():
                context.run_migrations()
                if sqlite:
                    broken = connection.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
                    if broken:
                        raise RuntimeError(f"the migration broke foreign keys: {broken[:5]}")
            connection.commit()
        finally:
            if connection.dialect.name == "postgresql":
                connection.execute(
                    text("SELECT pg_advisory_unlock(:id)"), {"id": _ADVISORY_LOCK_ID}
                )
                connection.commit()
    engine.dispose()


if context.is_offline_mode():
    raise SystemExit("offline (SQL script) migrations are not supported; run them online")
run_migrations_online()
