"""The interactive API documentation: /docs (Swagger UI) and /redoc (ReDoc).

FastAPI's own pages load their scripts and styles from a public CDN, so on a closed network
they are blank. These pages load them from the service itself (`/docs/assets/`): Swagger UI's
and ReDoc's released bundles are vendored in app/static/ with their licences beside them (see
app/static/README.md for the versions and how to update them). Nothing on either page names
another host: no favicon from elsewhere, no web fonts, no online validator badge.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.staticfiles import StaticFiles
from starlette.responses import HTMLResponse

ASSETS_DIR = Path(__file__).resolve().parent.parent / "static"
ASSETS_PATH = "/docs/assets"


def install_docs(app: FastAPI) -> None:
    """Serve /docs, /redoc and their assets (the app is made with `docs_url=None` and
    `redoc_url=None`, so that FastAPI's CDN pages are not there too)."""
    openapi_path = app.openapi_url or "/openapi.json"
    app.mount(ASSETS_PATH, StaticFiles(directory=ASSETS_DIR), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    async def swagger_ui(request: Request) -> HTMLResponse:
        """Swagger UI on the OpenAPI document."""
        root = request.scope.get("root_path", "")
        return get_swagger_ui_html(
            openapi_url=root + openapi_path,
            title=f"{app.title} - Swagger UI",
            swagger_js_url=f"{root}{ASSETS_PATH}/swagger_ui/swagger-ui-bundle.js",
            swagger_css_url=f"{root}{ASSETS_PATH}/swagger_ui/swagger-ui.css",
            swagger_favicon_url=f"{root}{ASSETS_PATH}/swagger_ui/favicon-32x32.png",
            # Swagger UI would otherwise show a badge fetched from its public validator.
            swagger_ui_parameters={"validatorUrl": None},
        )

    @app.get("/redoc", include_in_schema=False)
    async def redoc(request: Request) -> HTMLResponse:
        """ReDoc on the OpenAPI document."""
        root = request.scope.get("root_path", "")
        return get_redoc_html(
            openapi_url=root + openapi_path,
            title=f"{app.title} - ReDoc",
            redoc_js_url=f"{root}{ASSETS_PATH}/redoc/redoc.standalone.js",
            redoc_favicon_url=f"{root}{ASSETS_PATH}/swagger_ui/favicon-32x32.png",
            with_google_fonts=False,
        )
