"""Two versions, each saying one thing (docs/service.md, "Data and versions"): the service's
release, read from the installed package's metadata, and the model's, which every profile and
quote records. `riskpricing --version`, the OpenAPI document and /healthz show both."""

from __future__ import annotations

import json
from importlib import metadata

import pytest
from fastapi.testclient import TestClient

from app.cli import main, openapi_document
from models import MODEL_VERSION

#: pyproject.toml's version, as the installed package states it (not through the code).
RELEASE = metadata.version("riskpricing")


def test_riskpricing_version_prints_the_release_and_the_model(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit) as exited:
        main(["--version"])
    assert exited.value.code == 0
    assert capsys.readouterr().out == f"riskpricing {RELEASE} (model {MODEL_VERSION})\n"


def test_the_openapi_document_says_which_version_is_which() -> None:
    info = json.loads(openapi_document())["info"]
    # It was the model's version, which is not the software's.
    assert info["version"] == RELEASE
    assert info["x-model-version"] == MODEL_VERSION
    assert "x-model-version" in info["description"]


def test_health_answers_name_both_versions(client: TestClient) -> None:
    for path, status in (("/healthz", "ok"), ("/readyz", "ready")):
        assert client.get(path).json() == {
            "status": status,
            "version": RELEASE,
            "model_version": MODEL_VERSION,
        }
