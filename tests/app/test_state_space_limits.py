"""D is refused over its limit where it is computed, before anything of size D is built.

Found in review: `{"detect_s": 1e260, "deadline_s": 1e-132}` made the solve build a list of
5e260 interval edges before `max_intervals` was looked at (it never answered), and so did
state-counts with `n_intervals` 10^9 or a tiny `sigma_s`, and `create-tenant --state-space`.
The hostile requests run in a child process under a timeout and an address-space cap, so that
a regression fails here instead of hanging the suite.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.config import Settings
from tests.app.conftest import ROOT, TenantKey
from tests.app.hostile_request_peer import cap_address_space

VEHICLE_LIMIT = Settings.model_fields["max_intervals"].default
SOLVE_LIMIT = Settings.model_fields["max_solve_intervals"].default

#: (config, the field that made D large)
HOSTILE_CONFIGS: list[tuple[dict[str, Any], str]] = [
    ({"detect_s": 1e260, "deadline_s": 1e-132}, "config.detect_s"),
    ({"n_intervals": 10**9, "frame_period_s": 1e-12}, "config.n_intervals"),
    ({"sigma_s": 1e-10, "frame_period_s": 1e-12}, "config.sigma_s"),
    ({"detect_s": 1.7e308, "deadline_s": 5e-324, "sigma_s": 5e-324}, "config.sigma_s"),
]
SOLVE_PARAMETERS = {"alpha": 0.02, "beta": 0.34, "p0": 0.9, "p3": 0.01}
COUNTS = {"transitions": [{"from": 0, "to": 0, "count": 1}]}
#: Generous for a child that starts the app and sends eight requests; a run-away never ends.
TIMEOUT_S = 120


def _hostile_requests() -> list[dict[str, Any]]:
    requests = []
    for index, (config, _) in enumerate(HOSTILE_CONFIGS):
        requests.append(
            {
                "method": "POST",
                "path": "/v1/model/solve",
                "json": {"config": config, **SOLVE_PARAMETERS},
            }
        )
        requests.append(
            {
                "method": "POST",
                "path": f"/v1/vehicles/hostile-{index}/state-counts",
                "json": {"config": config, **COUNTS},
            }
        )
    return requests


def test_a_hostile_config_is_refused_with_the_limit_before_anything_is_built(
    tmp_path: Path,
) -> None:
    requests = _hostile_requests()
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "tests.app.hostile_request_peer",
            f"sqlite:///{tmp_path}/hostile.db",
            str(tmp_path / "batches"),
        ],
        cwd=ROOT,
        input=json.dumps(requests),
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=True,
    )
    answers = [json.loads(line) for line in result.stdout.splitlines()]
    assert len(answers) == len(requests)
    expected_fields = [field for _, field in HOSTILE_CONFIGS for _ in range(2)]
    for request, answer, field in zip(requests, answers, expected_fields, strict=True):
        limit = SOLVE_LIMIT if request["path"] == "/v1/model/solve" else VEHICLE_LIMIT
        assert answer["status"] == 422, (request, answer)
        body = answer["body"]
        assert body["type"].endswith("limit-exceeded")
        assert (body["field"], body["limit"]) == (field, limit)
        assert f"limit of {limit:,}" in body["detail"]


def test_create_tenant_refuses_a_hostile_state_space(tmp_path: Path) -> None:
    env = {"RISKPRICING_DATABASE_URL": f"sqlite:///{tmp_path}/cli.db", "PATH": ""}
    for config, field in HOSTILE_CONFIGS:
        result = subprocess.run(
            [
                sys.executable,
                "-m",
                "app.cli",
                "create-tenant",
                "acme",
                "--state-space",
                json.dumps(config),
            ],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S,
            preexec_fn=cap_address_space,
        )
        assert result.returncode == 2, result.stderr
        assert field in result.stderr
        assert f"limit of {VEHICLE_LIMIT:,}" in result.stderr
        assert "created" not in result.stdout


@pytest.mark.parametrize(
    ("path", "limit", "body"),
    [
        ("/v1/model/solve", SOLVE_LIMIT, SOLVE_PARAMETERS),
        ("/v1/vehicles/at-limit/state-counts", VEHICLE_LIMIT, COUNTS),
    ],
)
def test_the_largest_d_is_accepted_and_one_more_refused(
    client: TestClient, tenant: TenantKey, path: str, limit: int, body: dict[str, Any]
) -> None:
    def config(n_intervals: int) -> dict[str, Any]:
        # sigma = 1e-3 s, above the frame period 1e-4 s.
        return {
            "frame_period_s": 1e-4,
            "detect_s": 0.8 + n_intervals / 1000,
            "deadline_s": 0.8,
            "n_intervals": n_intervals,
            "conflict_state": 1,
        }

    over = client.post(path, json={"config": config(limit + 1), **body}, headers=tenant.headers)
    assert over.status_code == 422, over.text
    assert (over.json()["field"], over.json()["limit"]) == ("config.n_intervals", limit)
    at = client.post(path, json={"config": config(limit), **body}, headers=tenant.headers)
    assert at.status_code in (200, 201), at.text
    assert at.json()["config"]["n_intervals"] == limit
