"""The garbage collector as a started service leaves it (`app.main.tune_collector`)."""

from __future__ import annotations

import gc

from fastapi.testclient import TestClient

import app.main
from app.main import YOUNG_COLLECTION_THRESHOLD


def test_a_started_service_has_frozen_what_start_up_made_and_collects_young_objects_rarely(
    client: TestClient,
) -> None:
    """The caches' objects are then scanned only by rare full passes, and start-up's never
    (what a batch job or a calibration imports later is frozen after it:
    tests/app/test_lazy_imports.py)."""
    assert gc.get_freeze_count() > 0
    assert not any(found is vars(app.main) for found in gc.get_objects())  # frozen
    assert gc.get_threshold()[0] == YOUNG_COLLECTION_THRESHOLD > 700
    assert client.get("/healthz").status_code == 200
