"""The shop-floor page at ``/``: static files of the package, no build step, no CDN.

``GET /`` answers ``service/static/page/index.html``; its script and style sheet
are answered from the same folder under ``/page/``. The page talks to the /v1
routes only (with ``X-API-Key`` when the server has keys), so it needs no key
itself to be served.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse

__all__ = ["PAGE_DIR", "router"]

#: The page's files.
PAGE_DIR = Path(__file__).resolve().parents[1] / "static" / "page"

#: The files ``/page/`` serves, with their media types (nothing else in the folder).
_ASSETS = {
    "app.js": "text/javascript; charset=utf-8",
    "style.css": "text/css; charset=utf-8",
}

router = APIRouter(tags=["page"], include_in_schema=False)


@router.get("/")
def index() -> FileResponse:
    """The page."""
    return FileResponse(PAGE_DIR / "index.html", media_type="text/html; charset=utf-8",
                        headers={"Cache-Control": "no-cache"})


@router.get("/page/{name}")
def asset(name: str) -> FileResponse:
    """One of the page's files."""
    media_type = _ASSETS.get(name)
    if media_type is None:
        raise HTTPException(status_code=404, detail=f"no page file {name}")
    return FileResponse(PAGE_DIR / name, media_type=media_type,
                        headers={"Cache-Control": "no-cache"})
