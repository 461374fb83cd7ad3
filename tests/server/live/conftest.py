"""Fixtures of the live-server tests: a small MM/SS scenario, fixed tokens, a virtual clock."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
import pytest_asyncio
from fastapi import FastAPI

from mmteleop.server.live.app import create_app
from mmteleop.server.live.settings import Settings
from mmteleop.server.live.state import LiveState
from mmteleop.vtime import VirtualClock

HERE = Path(__file__).resolve().parent
SCENARIO = HERE / "live_mmss.toml"
TOKENS = {"c1": "tok-c1", "c2": "tok-c2", "c3": "tok-c3", "viewer": "tok-viewer"}


def settings_for(tmp_path: Path, **over: Any) -> Settings:
    """Settings on the test scenario with fixed tokens and a log in ``tmp_path``."""
    base: dict[str, Any] = {
        "scenario": str(SCENARIO),
        "log_path": tmp_path / "s.sqlite",
        "tokens": TOKENS,
        "observers": ["viewer"],
    }
    base.update(over)
    return Settings(**base)


def auth(console: str) -> dict[str, str]:
    """The Authorization header of ``console``."""
    return {"Authorization": f"Bearer {TOKENS[console]}"}


@dataclass
class Live:
    """An app under a virtual clock, its state and an httpx client on the ASGI transport."""

    app: FastAPI
    clock: VirtualClock
    state: LiveState
    http: httpx.AsyncClient
    frames: dict[str, list[str]] = field(default_factory=dict)

    def advance(self, t: float) -> None:
        """Move the virtual clock to ``t`` [s] and run everything due."""
        self.clock.advance_to(t)
        self.state.engine.pump(self.state.now())

    def attach(self, console: str) -> list[str]:
        """Connect a fake socket for ``console``; returns the list its frames land in."""
        box: list[str] = []
        self.frames[console] = box
        self.state.engine.connect(console, box.append, self.state.now())
        return box


@asynccontextmanager
async def open_live(tmp_path: Path, **over: Any) -> AsyncIterator[Live]:
    """The app (settings overridden by ``over``) under a virtual clock, lifespan entered."""
    clock = VirtualClock()
    app = create_app(settings_for(tmp_path, **over), clock)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1:8000") as http:
            yield Live(app, clock, app.state.live, http)


@pytest_asyncio.fixture
async def live(tmp_path: Path) -> AsyncIterator[Live]:
    """The app with emulated delays, driven by a virtual clock (nothing moves by itself)."""
    async with open_live(tmp_path) as lv:
        yield lv


@pytest.fixture
def scenario_path() -> Path:
    return SCENARIO
