"""An issued quote is serialised once (services.quote_bodies): the response, the idempotency
record and the stored row are byte for byte what `json_response(QuoteOut(...))` writes, and a
dry run's answer what `json_response(QuotePreview(...))` writes."""

from __future__ import annotations

import math
from datetime import UTC, datetime
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from app.db.engine import make_engine
from app.responses import json_response
from app.schemas.quotes import QuoteOut, QuotePreview
from app.services.quote_bodies import QuoteBody
from tests.app.conftest import TenantKey
from tests.app.test_calibrations import claim_rows
from tests.app.test_priors import MANUAL, fleet_counts, post_fleet
from tests.app.test_quotes import QUOTE


@pytest.fixture
def priced(client: TestClient, tenant: TenantKey) -> TenantKey:
    """A fleet of 30 thin vehicles with a calibration and then a prior active (so the
    calibration is stale: every optional block of a quote is there)."""
    post_fleet(client, tenant, fleet_counts(30, seed=3))
    rows = claim_rows(client, tenant, 30)
    made = client.post(
        "/v1/calibrations",
        json={"currency": "EUR", "rows": rows, "activate": True},
        headers=tenant.headers,
    )
    assert made.status_code == 201, made.text
    prior = client.post("/v1/priors", json={**MANUAL, "activate": True}, headers=tenant.headers)
    assert prior.status_code == 201, prior.text
    return tenant


REQUESTS: list[dict[str, Any]] = [
    {**QUOTE, "vehicle_id": "v-1"},
    {**QUOTE, "vehicle_id": "v-2", "pricing": {**QUOTE["pricing"], "basis": "mle"}},
    {
        **QUOTE,
        "vehicle_id": "v-3",
        "traffic": [
            {"share": 0.25, "density_veh_per_km": 12},
            {"share": 0.75, "flow_veh_per_h": 900, "speed_km_per_h": 60},
        ],
        "overrides": {"alpha": 0.01},
    },
    {**QUOTE, "vehicle_id": "never-seen", "new_vehicle": True},
]


def old_body(preview: QuotePreview, quote_id: str, created_at: datetime) -> bytes:
    """What the route wrote before bodies were serialised once: a QuoteOut through
    `json_response`."""
    issued = preview.model_copy(update={"created_at": created_at})
    return bytes(json_response(QuoteOut(quote_id=quote_id, **dict(issued))).body)


@pytest.mark.parametrize("request_body", REQUESTS, ids=["posterior", "mle", "two-items", "new"])
def test_a_body_issued_or_previewed_is_the_models_json(
    client: TestClient, priced: TenantKey, request_body: dict[str, Any]
) -> None:
    answer = client.post("/v1/quotes?dry_run=true", json=request_body, headers=priced.headers)
    assert answer.status_code == 200, answer.text
    preview = QuotePreview.model_validate_json(answer.content)
    quote_id = "q_" + "0123456789abcdef" * 2
    for created_at in (
        datetime(2026, 12, 18, 14, 0, 0, 123456, tzinfo=UTC),
        datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC),  # no microseconds
    ):
        body = QuoteBody.of(preview)
        assert body.issue(quote_id, created_at) == old_body(preview, quote_id, created_at)
        at = preview.model_copy(update={"created_at": created_at})
        assert body.preview(created_at) == bytes(json_response(at).body)


def test_the_response_the_replay_and_the_row_are_the_same_bytes(
    client: TestClient, priced: TenantKey, database_url: str
) -> None:
    headers = {**priced.headers, "Idempotency-Key": "bodies-1"}
    first = client.post("/v1/quotes", json=REQUESTS[0], headers=headers)
    assert first.status_code == 201, first.text
    quote = QuoteOut.model_validate_json(first.content)
    assert quote.band is not None
    assert quote.credibility is not None
    assert quote.calibration_stale
    assert first.content == bytes(json_response(quote).body)
    replay = client.post("/v1/quotes", json=REQUESTS[0], headers=headers)
    assert replay.headers["Idempotent-Replayed"] == "true"
    assert replay.content == first.content
    assert client.get(f"/v1/quotes/{quote.quote_id}", headers=priced.headers).json() == (
        first.json()
    )
    engine = make_engine(database_url)
    try:
        with engine.connect() as connection:
            stored = connection.execute(
                text("SELECT CAST(body AS TEXT) FROM quotes WHERE quote_id = :quote_id"),
                {"quote_id": quote.quote_id},
            ).scalar_one()
    finally:
        engine.dispose()
    assert stored.encode() == first.content


def test_a_figure_that_is_not_finite_is_refused_when_the_body_is_made(
    client: TestClient, priced: TenantKey
) -> None:
    answer = client.post("/v1/quotes?dry_run=true", json=REQUESTS[1], headers=priced.headers)
    preview = QuotePreview.model_validate_json(answer.content)
    with pytest.raises(ValueError, match="not JSON compliant"):
        QuoteBody.of(preview.model_copy(update={"aggregate_loss_sd": math.nan}))
