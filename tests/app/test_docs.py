"""/docs and /redoc work on a network without the internet.

Each page may name no other host (no `http://` or `https://` at all: every URL is the service's
own path), and every script, style sheet, icon and document it names is served by the service
with the content type a browser needs to use it. The vendored bundles keep their licences.
"""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

from app.api.docs import ASSETS_DIR

# Where a page names a URL: attributes, and Swagger UI's `url: '...'` option.
URL = re.compile(r"""(?:src|href|spec-url)="([^"]*)"|\burl: '([^']*)'""")
CONTENT_TYPES = {
    ".js": "text/javascript",
    ".css": "text/css",
    ".png": "image/png",
    ".json": "application/json",
}


@pytest.mark.parametrize(
    ("page", "asset_kinds"), [("/docs", {"js", "css", "png"}), ("/redoc", {"js", "png"})]
)
def test_a_documentation_page_names_only_the_services_own_urls(
    client: TestClient, page: str, asset_kinds: set[str]
) -> None:
    answer = client.get(page)
    assert answer.status_code == 200
    assert answer.headers["content-type"].startswith("text/html")
    html = answer.text
    assert not re.search(r"https?:|//[a-z]", html, re.IGNORECASE), html
    urls = [attribute or option for attribute, option in URL.findall(html)]
    assert "/openapi.json" in urls
    assets = [url for url in urls if url.startswith("/docs/assets/")]
    assert {url.rsplit(".", 1)[1] for url in assets} == asset_kinds
    for url in urls:
        served = client.get(url)
        assert served.status_code == 200, url
        suffix = "." + url.rsplit(".", 1)[1]
        assert served.headers["content-type"].startswith(CONTENT_TYPES[suffix]), url
        assert len(served.content) > 0, url


def test_the_vendored_bundles_keep_their_licences() -> None:
    for directory, files in {
        "swagger_ui": ["LICENSE", "NOTICE", "swagger-ui-bundle.js.LICENSE.txt"],
        "redoc": ["LICENSE", "redoc.standalone.js.LICENSE.txt"],
    }.items():
        for name in files:
            assert (ASSETS_DIR / directory / name).stat().st_size > 0, (directory, name)
