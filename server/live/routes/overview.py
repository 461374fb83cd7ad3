"""``/``: the supervisor's overview page; ``/overview/consoles``: where the consoles are.

The page (``server/live/static/overview.html`` with its script and style, package data of
:mod:`mmteleop.server.live` found with :mod:`importlib.resources`, so it is served from an
installed wheel as from the checkout) is the only thing
served without a token: it holds no data. It asks for a token (kept in the
browser's session storage, or taken from the URL *fragment* ``#token=...``, which
browsers never send to a server) and polls ``GET /session`` and
``GET /overview/consoles`` with ``Authorization: Bearer``, like any client.

Consoles register their URL (``POST /overview/consoles``, operator token) when
they start, so the page links to every console wherever it runs.
"""

from __future__ import annotations

from functools import cache
from importlib.resources import files
from typing import Any

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import Response
from pydantic import BaseModel, Field

from mmteleop.server.live.deps import OperatorDep, PrincipalDep

STATIC = files("mmteleop.server.live") / "static"
"""The page's files: package data (``[tool.setuptools.package-data]``)."""
_FILES = {"overview.js": "text/javascript", "overview.css": "text/css"}


@cache
def _read(name: str) -> bytes:
    """One of the page's files (read once; a few KiB each)."""
    return (STATIC / name).read_bytes()


router = APIRouter(tags=["overview"])


def _consoles(request: Request) -> dict[str, dict[str, Any]]:
    urls: dict[str, dict[str, Any]] | None = getattr(request.app.state, "console_urls", None)
    if urls is None:
        urls = request.app.state.console_urls = {}
    return urls


@router.get("/", include_in_schema=False)
async def page() -> Response:
    """The overview page (static; its data needs a token)."""
    return Response(_read("overview.html"), media_type="text/html")


@router.get("/static/{name}", include_in_schema=False)
async def asset(name: str) -> Response:
    """The page's script and style."""
    if name not in _FILES:
        raise HTTPException(404, f"no static file {name!r}")
    return Response(_read(name), media_type=_FILES[name])


class ConsoleLink(BaseModel):
    """Console -> server: where this console's browser page is."""

    console_id: str = Field(min_length=1, max_length=64)
    url: str = Field(min_length=1, max_length=300, pattern=r"^https?://")


@router.post("/overview/consoles", summary="Register this console's URL")
async def register(link: ConsoleLink, request: Request, who: OperatorDep) -> dict[str, Any]:
    who.require_console(link.console_id)
    state = request.app.state.live
    entry = {"url": link.url, "t": state.now()}
    _consoles(request)[link.console_id] = entry
    return {"console_id": link.console_id, **entry}


@router.get("/overview/consoles", summary="The registered console URLs")
async def consoles(request: Request, who: PrincipalDep) -> dict[str, Any]:
    return dict(_consoles(request))
