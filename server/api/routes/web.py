"""The browser UI (top-level ``web/``) and the rerun web viewer, served by the same app.

``/`` is the single page (hash-routed: ``/#/rigs/3``), ``/static/...`` its scripts and styles,
``/viewer/...`` the web viewer shipped in the installed rerun-sdk (server/api/viewer.py), so that the
viewer and the recordings it fetches share one origin. The pages talk to the HTTP API only.
"""
from __future__ import annotations

import mimetypes
from pathlib import Path

from fastapi import APIRouter, FastAPI, HTTPException, Request, status
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

from crossview.server.api.deps import ServicesDep

# Beside the server package, in both layouts (docs/architecture.md "Packaging"): the repository's
# top-level web/ in a checkout, crossview/web (package data) in an installed crossview.
WEB_DIR = Path(__file__).resolve().parents[3] / "web"
mimetypes.add_type("application/wasm", ".wasm")
mimetypes.add_type("text/javascript", ".js")

router = APIRouter(include_in_schema=False)


@router.get("/", response_class=HTMLResponse)
def index() -> FileResponse:
    return FileResponse(WEB_DIR / "index.html", media_type="text/html",
                        headers={"Cache-Control": "no-cache"})


@router.get("/viewer", response_class=RedirectResponse)
def viewer_root(request: Request) -> RedirectResponse:
    query = f"?{request.url.query}" if request.url.query else ""
    return RedirectResponse(f"/viewer/{query}", status_code=status.HTTP_307_TEMPORARY_REDIRECT)


@router.get("/viewer/{name:path}")
def viewer_file(name: str, services: ServicesDep) -> FileResponse:
    """The viewer's files; ``/viewer/?url=/api/runs/7/recording.rrd`` opens a run's recording."""
    from crossview.server.api.viewer import REQUIRED, OPTIONAL, ViewerUnavailable, viewer_dir

    name = name or "index.html"
    if name not in REQUIRED + OPTIONAL:  # a fixed list: no user-given name reaches a path
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"viewer file {name!r} not found")
    try:
        folder = viewer_dir(services.settings.data_dir)
    except ViewerUnavailable as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc)) from None
    path = folder / name
    if not path.is_file():
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"viewer file {name!r} not found")
    return FileResponse(path, headers={"Cache-Control": "no-cache"})


def mount(app: FastAPI) -> None:
    """Add the UI's routes to ``app`` (called once by create_app)."""
    app.include_router(router)
    app.mount("/static", StaticFiles(directory=WEB_DIR / "static"), name="static")
