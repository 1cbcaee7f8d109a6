"""The committed OpenAPI document is the app's, complete, and makes a working client."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from app.cli import OPENAPI_PATH, openapi_document
from tests.app.conftest import LiveServer, new_tenant
from tests.app.trips import simulated_trips

OPERATIONS = {
    ("get", "/healthz"): "healthz",
    ("get", "/readyz"): "readyz",
    ("post", "/v1/model/solve"): "solve_model",
    ("post", "/v1/vehicles/{vehicle_id}/trips"): "post_trip",
    ("post", "/v1/vehicles/{vehicle_id}/state-counts"): "post_state_counts",
    ("get", "/v1/vehicles/{vehicle_id}/profile"): "read_profile",
    ("get", "/v1/vehicles/{vehicle_id}/profiles"): "list_profiles",
    ("get", "/v1/vehicles/{vehicle_id}/quotes"): "list_vehicle_quotes",
    ("post", "/v1/quotes"): "create_quote",
    ("get", "/v1/quotes/{quote_id}"): "read_quote",
    ("post", "/v1/batches"): "create_batch",
    ("get", "/v1/batches/{job_id}"): "read_batch",
    ("post", "/v1/priors"): "create_prior",
    ("get", "/v1/priors"): "list_priors",
    ("get", "/v1/priors/active"): "read_active_prior",
    ("post", "/v1/priors/active/deactivate"): "deactivate_prior",
    ("get", "/v1/priors/jobs/{job_id}"): "read_prior_job",
    ("get", "/v1/priors/{prior_id}"): "read_prior",
    ("post", "/v1/priors/{prior_id}/activate"): "activate_prior",
    ("post", "/v1/calibrations"): "create_calibration",
    ("get", "/v1/calibrations"): "list_calibrations",
    ("get", "/v1/portfolio"): "read_portfolio",
    ("get", "/v1/calibrations/{calibration_id}"): "read_calibration",
    ("post", "/v1/calibrations/{calibration_id}/activate"): "activate_calibration",
    ("get", "/v1/tenant"): "read_tenant",
    ("patch", "/v1/tenant"): "update_tenant",
    ("get", "/v1/vehicles/{vehicle_id}/fit"): "read_fit",
}


def committed() -> dict[str, Any]:
    spec: dict[str, Any] = json.loads(OPENAPI_PATH.read_text(encoding="utf-8"))
    return spec


def test_committed_spec_matches_the_app() -> None:
    assert OPENAPI_PATH.read_text(encoding="utf-8") == openapi_document(), (
        "openapi/openapi.json is stale: run `riskpricing export-openapi` and commit it"
    )


def test_operation_ids_are_stable() -> None:
    spec = committed()
    found = {
        (method, path): op["operationId"]
        for path, methods in spec["paths"].items()
        for method, op in methods.items()
    }
    assert found == OPERATIONS


def test_every_field_is_documented_and_main_requests_have_examples() -> None:
    schemas = committed()["components"]["schemas"]
    undocumented = [
        f"{name}.{prop}"
        for name, schema in schemas.items()
        for prop, body in schema.get("properties", {}).items()
        if "description" not in body and "$ref" not in body
    ]
    assert undocumented == []
    for name in (
        "TripRequest",
        "QuoteRequest",
        "SolveRequest",
        "PriorRequest",
        "PriorOut",
        "CalibrationRequest",
        "CalibrationOut",
        "PortfolioOut",
        "TenantPatch",
        "TenantOut",
        "FitReport",
    ):
        assert schemas[name].get("examples"), name
    # Every /v1 operation needs the bearer key and documents its problems.
    for path, methods in committed()["paths"].items():
        for op in methods.values():
            if path.startswith("/v1"):
                assert op.get("security") == [{"HTTPBearer": []}], path
                assert {"401", "422"} <= set(op["responses"]), path


def test_a_generated_client_posts_a_trip_and_creates_a_quote(
    live_server: LiveServer, tmp_path: Path
) -> None:
    config = tmp_path / "config.json"
    config.write_text(json.dumps({"post_hooks": []}))
    package = tmp_path / "riskpricing_client"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "openapi_python_client",
            "generate",
            "--path",
            str(OPENAPI_PATH),
            "--meta",
            "none",
            "--output-path",
            str(package),
            "--config",
            str(config),
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    sys.path.insert(0, str(tmp_path))
    try:
        client_module = importlib.import_module("riskpricing_client.client")
        post_trip = importlib.import_module("riskpricing_client.api.vehicles.post_trip")
        create_quote = importlib.import_module("riskpricing_client.api.quotes.create_quote")
        models = importlib.import_module("riskpricing_client.models")
        tenant = new_tenant(live_server.database_url)
        with client_module.AuthenticatedClient(
            base_url=live_server.url, token=tenant.key
        ) as client:
            trip = models.TripRequest.from_dict(simulated_trips(1, seed=41)[0])
            posted = post_trip.sync_detailed("sdk-car", client=client, body=trip)
            assert posted.status_code == 201, posted.content
            assert posted.parsed.profile.version == 1
            quote = create_quote.sync(
                client=client,
                body=models.QuoteRequest.from_dict(
                    {
                        "vehicle_id": "sdk-car",
                        "currency": "EUR",
                        "exposure": {"trips_per_year": 500},
                        "severity": {"mean": 3000, "cv": 1.0},
                    }
                ),
            )
            assert isinstance(quote, models.QuoteOut), quote
            assert quote.profile_version == 1
            assert float(quote.gross_premium) >= 0.0
    finally:
        sys.path.remove(str(tmp_path))
        for name in [m for m in sys.modules if m.startswith("riskpricing_client")]:
            del sys.modules[name]


def test_the_pricing_and_quote_fields_are_described_as_they_are() -> None:
    """`Pricing.loading` read only "theta." (not the theta = alpha / gamma of the prior), and
    `band` and `credibility` said null for the per_state family, whose quotes carry them."""
    schemas = committed()["components"]["schemas"]
    loading = schemas["Pricing"]["properties"]["loading"]["description"]
    for principle in ("expected_value", "standard_deviation", "variance"):
        assert principle in loading
    assert "alpha / gamma" in loading
    for name in ("band", "credibility"):
        described = schemas["QuoteOut"]["properties"][name]["description"]
        assert "either model family" in described, name
