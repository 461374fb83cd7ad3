"""A live system for browser tests: server subprocess, consoles in a thread, chromium."""

from __future__ import annotations

import asyncio
import shutil
import subprocess
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest

from mmteleop.console.app.viser_app import ConsoleApp
from mmteleop.server.live.process import ServerProcess

HERE = Path(__file__).resolve().parent
SCENARIO = HERE / "handover.toml"
CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = HERE.parents[1] / "artifacts"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    # Software compositing, as chromium does on a machine without a usable GPU (it does
    # not composite with SwiftShader); without this flag SwiftShader composites the
    # whole page in the GPU process: the console drew 5.8 vs 13.4 frames/s, a trivial
    # WebGL page 20-26 vs 60 (benchmarks/bench_ceiling.py).
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",  # WebGL in software: no GPU here
    "--enable-unsafe-swiftshader",
]


@dataclass
class LiveSystem:
    """Server and consoles of one test module."""

    server: ServerProcess
    apps: dict[str, ConsoleApp]
    loop: asyncio.AbstractEventLoop

    def url(self, console: str) -> str:
        return self.apps[console].url

    def call(self, fn: object) -> object:
        """Run ``fn()`` on the consoles' loop and return its result."""

        async def run() -> object:
            return fn()  # type: ignore[operator]

        return asyncio.run_coroutine_threadsafe(run(), self.loop).result(10)


def _consoles_thread(apps: list[ConsoleApp], ready: threading.Event,
                     box: dict[str, object]) -> None:  # fmt: skip
    async def main() -> None:
        box["loop"] = asyncio.get_running_loop()
        tasks = [asyncio.create_task(a.run()) for a in apps]
        started = asyncio.gather(*(a.started.wait() for a in apps))
        await asyncio.wait([started, *tasks], timeout=120, return_when=asyncio.FIRST_COMPLETED)
        for t in tasks:
            if t.done():
                t.result()  # a console failed before starting: raise its error
        if not started.done():
            raise TimeoutError("consoles not up after 120 s")
        ready.set()
        await asyncio.gather(*tasks, return_exceptions=True)

    try:
        asyncio.run(main())
    except BaseException as err:  # reported to the fixture
        box["error"] = err
        ready.set()


@contextmanager
def running_consoles(server: ServerProcess, apps: list[ConsoleApp]) -> Iterator[LiveSystem]:
    """Run ``apps`` on one event loop in a thread until the block ends."""
    ready = threading.Event()
    box: dict[str, object] = {}
    th = threading.Thread(target=_consoles_thread, args=(apps, ready, box), daemon=True)
    th.start()
    try:
        if not ready.wait(150) or "error" in box:
            raise RuntimeError(f"consoles did not start: {box.get('error')!r}")
        loop = box["loop"]
        assert isinstance(loop, asyncio.AbstractEventLoop)
        yield LiveSystem(server, {a.console_id: a for a in apps}, loop)
    finally:
        loop_ = box.get("loop")
        if isinstance(loop_, asyncio.AbstractEventLoop) and not loop_.is_closed():
            for a in apps:
                loop_.call_soon_threadsafe(a.stop)
        th.join(20)


@pytest.fixture(scope="module")
def live_system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveSystem]:
    """``mmteleop server`` on the hand-over scenario and consoles c1, c2 (low-poly, any port)."""
    tmp = tmp_path_factory.mktemp("e2e")
    server = ServerProcess(SCENARIO, tmp / "session.sqlite")
    apps = [ConsoleApp(server.url, c, server.tokens[c], port=0, low_poly=True)
            for c in ("c1", "c2")]  # fmt: skip
    try:
        with running_consoles(server, apps) as live:
            yield live
    finally:
        server.stop()


def ensure_chromium() -> str | None:
    """Why chromium is unavailable (None if it is there); installs it as root if missing."""
    if CHROMIUM.exists():
        return None
    if shutil.which("apt-get") and hasattr(__import__("os"), "geteuid"):
        import os

        if os.geteuid() == 0:
            subprocess.run(
                "apt-get update -qq && apt-get install -y -qq chromium",
                shell=True,
                check=False,
                capture_output=True,
                timeout=600,
            )
    return None if CHROMIUM.exists() else f"Debian chromium not found at {CHROMIUM}"


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    """Headless Debian chromium under Playwright (skipped if chromium cannot be had)."""
    why = ensure_chromium()
    if why is not None:
        pytest.skip(why)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()
