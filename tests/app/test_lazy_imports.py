"""What only batches need is imported by a process's first of them, and frozen out of the
collector's full passes then (`app.lazy_imports`); the quote path never imports it, and a
calibration, fitted in the CPU pool's process, imports none of it into the worker.

Checked in a fresh interpreter, the service started as uvicorn starts it (its lifespan run):
in the test process other tests have imported everything already, so nothing could fail.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]

#: Libraries that neither start-up nor the quote and trip paths may import (scipy.stats: the
#: model calls scipy.special's functions instead, `models`).
LAZY = ["dask", "pandas", "pyarrow", "scipy.stats", "statsmodels"]

SERVICE_RUN = textwrap.dedent(
    """
    import gc, json, sys, time
    import numpy as np
    from fastapi.testclient import TestClient
    from app.config import Settings
    from app.main import create_app
    from models import RiskChain, StateSpace, simulate_trips
    from tests.app.trips import simulated_trips

    LAZY = LAZY_NAMES
    KEY = "lazy-imports-test-key-0123456789abcdef"
    HEADERS = {"Authorization": f"Bearer {KEY}"}
    QUOTE = {
        "currency": "EUR",
        "exposure": {"driving_hours_per_year": 400},
        "severity": {"mean": 4500, "cv": 1.2},
        "pricing": {"principle": "standard_deviation", "loading": 0.1, "expense_ratio": 0.25},
    }
    directory = sys.argv[1]
    settings = Settings(
        database_url=f"sqlite:///{directory}/riskpricing.db",
        batch_dir=f"{directory}/batches",
        bootstrap_api_key=KEY,
        batch_poll_s=0.05,
    )

    def loaded():
        return [name for name in LAZY if name in sys.modules]

    def run(step):
        # What a step imported, whether each module of it is frozen, and whether the
        # collector was frozen again.
        before, frozen_before = set(sys.modules), gc.get_freeze_count()
        step()
        new = sorted(set(sys.modules) - before)
        tracked = {id(found) for found in gc.get_objects()}
        return {
            "new": sorted({name.split(".")[0] for name in new}),
            "unfrozen": [name for name in new if id(vars(sys.modules[name])) in tracked],
            "froze_again": gc.get_freeze_count() > frozen_before,
        }

    def batch():
        rows = ["vehicle_id,trip_id,t_s,ttc_s"] + [
            f"b-{v},t-{t},{i * 0.1:.1f},{'' if i % 7 == 0 else 2 + (i % 5) * 0.5}"
            for v in range(3) for t in range(2) for i in range(50)
        ]
        made = client.post(
            "/v1/batches", content="\\n".join(rows) + "\\n",
            headers={**HEADERS, "Content-Type": "text/csv"},
        )
        assert made.status_code == 202, made.text
        job = made.json()
        while job["status"] not in ("succeeded", "failed"):
            time.sleep(0.05)
            job = client.get(f"/v1/batches/{job['job_id']}", headers=HEADERS).json()
        assert job["status"] == "succeeded", job

    space = StateSpace.from_config()
    rng = np.random.default_rng(3)
    rows = []

    def calibration():
        made = client.post("/v1/calibrations", json={"currency": "EUR", "rows": rows},
                           headers=HEADERS)
        assert made.status_code == 201, made.text

    with TestClient(create_app(settings)) as client:
        result = {"at_start": loaded()}
        for body in simulated_trips(2, seed=1):
            made = client.post("/v1/vehicles/car/trips", json=body, headers=HEADERS)
            assert made.status_code == 201, made.text
        quoted = client.post("/v1/quotes", json={**QUOTE, "vehicle_id": "car"},
                             headers=HEADERS)
        assert quoted.status_code == 201, quoted.text
        result["after_trips_and_a_quote"] = loaded()
        result["first_batch"] = run(batch)
        result["second_batch"] = run(batch)
        for index in range(20):
            gamma, theta = rng.beta(6, 14), rng.beta(4, 6)
            chain = RiskChain.from_parameters(
                space, alpha=gamma * theta, beta=gamma * (1 - theta), p0=0.9, p3=0.02
            )
            counts = simulate_trips(chain, 3, seed=index).counts()
            made = client.post(
                f"/v1/vehicles/c-{index}/state-counts",
                json={"config": {}, "transition_counts": counts.matrix.tolist(), "n_trips": 3},
                headers=HEADERS,
            )
            assert made.status_code == 201, made.text
            h0 = client.get(f"/v1/vehicles/c-{index}/profile", headers=HEADERS).json()["h0"]
            trips = float(rng.integers(200, 2000))
            rows.append({
                "vehicle_id": f"c-{index}", "period_start": "2025-01-01",
                "period_end": "2025-12-31", "exposure_trips": trips,
                "claim_count": int(rng.poisson(0.5 * trips * h0)),
            })
        result["first_calibration"] = run(calibration)
        result["second_calibration"] = run(calibration)
    print(json.dumps(result))
    """
).replace("LAZY_NAMES", repr(LAZY))


@pytest.fixture(scope="module")
def service_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One service's start-up, trips and a quote, two batch jobs and two calibrations."""
    directory = tmp_path_factory.mktemp("lazy_imports")
    result = subprocess.run(
        [sys.executable, "-c", SERVICE_RUN, str(directory)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=False,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    found: dict[str, Any] = json.loads(result.stdout.strip().splitlines()[-1])
    return found


def test_a_started_service_has_not_imported_what_only_batches_and_calibrations_need(
    service_run: dict[str, Any],
) -> None:
    assert service_run["at_start"] == []
    assert service_run["after_trips_and_a_quote"] == []


def test_a_first_batch_imports_pyarrow_and_pandas_then_freezes_them_and_a_second_nothing(
    service_run: dict[str, Any],
) -> None:
    """pyarrow imports pandas at its first conversion: imported ahead, so frozen too."""
    first = service_run["first_batch"]
    assert {"pyarrow", "pandas"} <= set(first["new"])
    assert first["froze_again"]
    assert first["unfrozen"] == []
    assert service_run["second_batch"]["new"] == []


def test_a_calibration_does_not_import_statsmodels_into_the_worker(
    service_run: dict[str, Any],
) -> None:
    """Its fit runs in the CPU pool's process, which imports it (and holds its memory)
    instead of the worker."""
    for run in ("first_calibration", "second_calibration"):
        assert "statsmodels" not in service_run[run]["new"], run
