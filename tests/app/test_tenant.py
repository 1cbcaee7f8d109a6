"""The tenant route and its model family (docs/model.md, section 14): read, changed, recorded by
quotes, chosen at creation; the migration that adds it upgrades an existing database."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from alembic import command
from fastapi.testclient import TestClient
from sqlalchemy import text
from sqlalchemy.exc import IntegrityError

from app.config import Settings
from app.db.engine import make_engine
from app.db.migrate import alembic_config
from app.main import create_app
from tests.app.conftest import TenantKey

ROOT = Path(__file__).resolve().parents[2]
COUNTS = {"config": {}, "transitions": [{"from": 0, "to": 1, "count": 30}]}


def test_a_tenant_reads_itself_with_the_paper_family_by_default(
    client: TestClient, tenant: TenantKey
) -> None:
    answer = client.get("/v1/tenant", headers=tenant.headers)
    assert answer.status_code == 200, answer.text
    body = answer.json()
    assert body["model_family"] == "paper"
    assert body["config"]["n_intervals"] == 8
    assert body["name"]


def test_patching_the_family_changes_it_for_this_tenant_only(
    client: TestClient, tenant: TenantKey, other_tenant: TenantKey
) -> None:
    patched = client.patch("/v1/tenant", json={"model_family": "per_state"}, headers=tenant.headers)
    assert patched.status_code == 200, patched.text
    assert patched.json()["model_family"] == "per_state"
    assert client.get("/v1/tenant", headers=tenant.headers).json()["model_family"] == "per_state"
    assert client.get("/v1/tenant", headers=other_tenant.headers).json()["model_family"] == "paper"
    again = client.patch("/v1/tenant", json={"model_family": "per_state"}, headers=tenant.headers)
    assert again.status_code == 200
    back = client.patch("/v1/tenant", json={"model_family": "paper"}, headers=tenant.headers)
    assert back.json()["model_family"] == "paper"


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"model_family": "saturated"}, "/model_family"),
        ({}, "/model_family"),
        ({"model_family": "paper", "name": "other"}, "/name"),
    ],
)
def test_a_bad_patch_is_a_problem_naming_the_field_and_changes_nothing(
    client: TestClient, tenant: TenantKey, body: dict[str, str], field: str
) -> None:
    answer = client.patch("/v1/tenant", json=body, headers=tenant.headers)
    assert answer.status_code == 422, answer.text
    assert answer.headers["content-type"].startswith("application/problem+json")
    assert field in [error["pointer"] for error in answer.json()["errors"]]
    assert client.get("/v1/tenant", headers=tenant.headers).json()["model_family"] == "paper"


def test_the_tenant_route_needs_a_key(client: TestClient) -> None:
    assert client.get("/v1/tenant").status_code == 401
    assert client.patch("/v1/tenant", json={"model_family": "paper"}).status_code == 401


def test_create_tenant_takes_the_family(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path}/cli.db"
    env = {"RISKPRICING_DATABASE_URL": url, "PATH": ""}

    def create(*extra: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "app.cli", "create-tenant", *extra],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
        )

    refused = create("acme", "--model-family", "saturated")
    assert refused.returncode == 2
    assert "--model-family" in refused.stderr
    made = create("acme", "--model-family", "per_state")
    assert made.returncode == 0, made.stderr
    key = made.stdout.strip().splitlines()[-1]
    with TestClient(create_app(Settings(database_url=url))) as service:
        answer = service.get("/v1/tenant", headers={"Authorization": f"Bearer {key}"})
        assert answer.json()["model_family"] == "per_state"


def test_the_migration_gives_existing_tenants_the_paper_family(new_database_url: str) -> None:
    config = alembic_config(new_database_url)
    command.upgrade(config, "0004")
    engine = make_engine(new_database_url)
    try:
        with engine.begin() as connection:
            connection.execute(
                text("INSERT INTO tenants (name, created_at) VALUES ('old', CURRENT_TIMESTAMP)")
            )
        command.upgrade(config, "head")
        with engine.connect() as connection:
            family = connection.scalar(text("SELECT model_family FROM tenants WHERE name = 'old'"))
        assert family == "paper"
        with pytest.raises(IntegrityError), engine.begin() as connection:
            connection.execute(text("UPDATE tenants SET model_family = 'saturated'"))
        command.downgrade(config, "0004")
        command.upgrade(config, "head")
    finally:
        engine.dispose()


def test_downgrading_the_family_keeps_every_tenants_data(new_database_url: str) -> None:
    config = alembic_config(new_database_url)
    command.upgrade(config, "head")
    settings = Settings(database_url=new_database_url, bootstrap_api_key="k" * 40)
    with TestClient(create_app(settings)) as service:
        posted = service.post(
            "/v1/vehicles/kept/state-counts",
            json=COUNTS,
            headers={"Authorization": f"Bearer {'k' * 40}"},
        )
        assert posted.status_code == 201, posted.text
    tables = ("tenants", "api_keys", "vehicles", "count_uploads", "risk_profiles")
    engine = make_engine(new_database_url)
    try:

        def rows() -> dict[str, int]:
            with engine.connect() as connection:
                return {
                    table: int(connection.scalar(text(f"SELECT count(*) FROM {table}")) or 0)
                    for table in tables
                }

        before = rows()
        assert all(before.values()), before
        command.downgrade(config, "0004")
        assert rows() == before
        command.upgrade(config, "head")
        assert rows() == before
    finally:
        engine.dispose()
