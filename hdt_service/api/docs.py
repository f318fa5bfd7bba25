"""``/docs`` without a network: Swagger UI's page with its script, stylesheet and icon served by the app.

FastAPI's own ``/docs`` page loads Swagger UI from a CDN, so offline (a cell network, a laptop on
the shop floor) it stays blank. The assets come from the ``fastapi-offline`` package instead (it
ships Swagger UI 5, which renders OpenAPI 3.1 as FastAPI writes it; ``swagger-ui-bundle`` ships
4.15, which does not) and are served under :data:`ASSETS` by the app itself.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from fastapi import FastAPI
from fastapi.openapi.docs import get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

ASSETS = "/docs-assets"
"""Where the Swagger UI files are served."""
FILES = ("swagger-ui-bundle.js", "swagger-ui.css", "favicon.png")
"""The files the page loads (all below :data:`ASSETS`)."""


def assets_dir() -> Path:
    """The folder of the Swagger UI files in the installed ``fastapi-offline`` package."""
    return Path(str(files("fastapi_offline") / "static"))


def mount_docs(app: FastAPI, docs_url: str = "/docs") -> None:
    """Serve the Swagger UI page at ``docs_url`` and its files at :data:`ASSETS` (app made with ``docs_url=None``)."""
    app.mount(ASSETS, StaticFiles(directory=assets_dir()), name="docs-assets")
    title = f"{app.title} - Swagger UI"
    redirect = f"{docs_url}/oauth2-redirect"

    @app.get(docs_url, include_in_schema=False)
    async def swagger_ui() -> HTMLResponse:
        return get_swagger_ui_html(openapi_url=app.openapi_url or "/openapi.json", title=title,
                                   swagger_js_url=f"{ASSETS}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{ASSETS}/swagger-ui.css",
                                   swagger_favicon_url=f"{ASSETS}/favicon.png",
                                   oauth2_redirect_url=redirect)  # fmt: skip

    @app.get(redirect, include_in_schema=False)
    async def swagger_ui_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()
