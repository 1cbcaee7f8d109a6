"""Service test fixtures: one migrated database per backend, one tenant per test.

Every test gets a fresh tenant with its own API key, so tests are isolated by tenancy (which
the service must enforce anyway) while the app's own commits stay real: the concurrency and
idempotency tests need them, which rules out wrapping each test in a rolled-back transaction.

PostgreSQL: a throw-away database on 127.0.0.1:5432 (trust auth). Where none is reachable the
PostgreSQL variants skip with the reason, except in CI (CI set), where they fail.
"""

from __future__ import annotations

import os
import secrets
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.db.engine import make_engine, make_session_factory, make_write_engine
from app.main import create_app
from app.services.tenants import create_tenant

PG_HOST = os.environ.get("RISKPRICING_TEST_PG_HOST", "127.0.0.1")
PG_ADMIN_URL = f"postgresql://postgres@{PG_HOST}:5432/postgres"
ROOT = Path(__file__).resolve().parents[2]


def _postgres_available() -> str | None:
    """None if PostgreSQL answers, else why not."""
    try:
        import psycopg

        with psycopg.connect(PG_ADMIN_URL, connect_timeout=3):
            return None
    except Exception as exc:
        return f"PostgreSQL at {PG_HOST}:5432 is not reachable ({type(exc).__name__}: {exc})"


def throwaway_database(backend: str, sqlite_path: Path, prefix: str) -> Iterator[str]:
    """A new empty database: a SQLite file at `sqlite_path`, or a PostgreSQL database dropped
    afterwards (skipped with the reason where none answers, failed in CI)."""
    if backend == "sqlite":
        yield f"sqlite:///{sqlite_path}"
        return
    reason = _postgres_available()
    if reason is not None:
        if os.environ.get("CI"):
            pytest.fail(f"CI requires the PostgreSQL run: {reason}")
        pytest.skip(reason)
    import psycopg

    name = f"{prefix}_{secrets.token_hex(4)}"
    with psycopg.connect(PG_ADMIN_URL, autocommit=True) as admin:
        admin.execute(f'CREATE DATABASE "{name}"')
    try:
        yield f"postgresql://postgres@{PG_HOST}:5432/{name}"
    finally:
        with psycopg.connect(PG_ADMIN_URL, autocommit=True) as admin:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(scope="session", params=["sqlite", "postgresql"])
def database_url(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[str]:
    """The suite's database of each backend, migrated by the `client` fixture."""
    sqlite_path = tmp_path_factory.mktemp("sqlite") / "riskpricing.db"
    yield from throwaway_database(request.param, sqlite_path, "riskpricing_test")


@pytest.fixture(params=["sqlite", "postgresql"])
def new_database_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """A database nothing has touched yet, of each backend."""
    yield from throwaway_database(request.param, tmp_path / "new.db", "riskpricing_new")


@pytest.fixture
def postgres_url(tmp_path: Path) -> Iterator[str]:
    """A new PostgreSQL database, for what only PostgreSQL has (connections to cut, two
    writers at once)."""
    yield from throwaway_database("postgresql", tmp_path / "unused.db", "riskpricing_pg")


@pytest.fixture(scope="session")
def settings(database_url: str, tmp_path_factory: pytest.TempPathFactory) -> Settings:
    # Batch workers run only where a test asks for one (tests/app/test_batches.py). Uploads
    # go to a directory of this run's own, not the checkout's (two workers run the suite).
    return Settings(
        run_batch_worker=False,
        batch_dir=str(tmp_path_factory.mktemp("batches")),
        database_url=database_url,
        bootstrap_api_key="bootstrap-test-key-0123456789abcdef",
        max_body_bytes=8 * 1024 * 1024,
    )


@pytest.fixture(scope="session")
def client(settings: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(settings), raise_server_exceptions=False) as test_client:
        yield test_client


#: Read and write session factories on one database (the `sessions` fixture).
Sessions = tuple[sessionmaker[Session], sessionmaker[Session]]


@dataclass(frozen=True)
class TenantKey:
    name: str
    key: str

    @property
    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.key}"}


def new_tenant(database_url: str) -> TenantKey:
    engine = make_write_engine(make_engine(database_url))
    try:
        with make_session_factory(engine).begin() as session:
            name = f"tenant-{secrets.token_hex(6)}"
            _, key = create_tenant(session, name)
    finally:
        engine.dispose()
    return TenantKey(name, key)


@pytest.fixture
def sessions(database_url: str, client: TestClient) -> Iterator[Sessions]:
    """Read and write sessions on the suite's database (the client has migrated it)."""
    engine = make_engine(database_url)
    try:
        yield make_session_factory(engine), make_session_factory(make_write_engine(engine))
    finally:
        engine.dispose()


@pytest.fixture
def tenant(database_url: str, client: TestClient) -> TenantKey:
    """A fresh tenant (the client fixture has migrated the database)."""
    return new_tenant(database_url)


@pytest.fixture
def other_tenant(database_url: str, client: TestClient) -> TenantKey:
    return new_tenant(database_url)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def wait_until_healthy(
    url: str, process: subprocess.Popen[bytes], *, timeout_s: float = 120
) -> None:
    """Wait until the service at `url` answers /healthz; a RuntimeError if its process ends or
    `timeout_s` passes first."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if httpx.get(url + "/healthz", timeout=1).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        if process.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"the service at {url} did not start")
        time.sleep(0.2)


@dataclass(frozen=True)
class LiveServer:
    url: str
    database_url: str


@pytest.fixture(scope="session")
def live_server(settings: Settings, client: TestClient) -> Iterator[LiveServer]:
    """The app under a real uvicorn process, on the same database."""
    port = _free_port()
    env = {
        **os.environ,
        "RISKPRICING_DATABASE_URL": settings.database_url,
        "RISKPRICING_BOOTSTRAP_API_KEY": "unused-bootstrap-key-0123456789abcdef",
        "RISKPRICING_RUN_BATCH_WORKER": "false",
    }
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "uvicorn",
            "app.main:app",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--log-level",
            "warning",
        ],
        cwd=ROOT,
        env=env,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        wait_until_healthy(url, process, timeout_s=60)
        yield LiveServer(url, settings.database_url)
    finally:
        process.terminate()
        process.wait(timeout=20)
