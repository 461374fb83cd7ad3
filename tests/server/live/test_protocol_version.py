"""The protocol version at the door (mmteleop/wire.py): parties of different versions
refuse each other at connect, with one line naming both versions, before any command."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path

import pytest
from starlette.exceptions import StarletteDeprecationWarning
from starlette.websockets import WebSocketDisconnect
from websockets.asyncio.server import ServerConnection, serve

with warnings.catch_warnings():  # Starlette 1.x prefers httpx2; httpx is what we depend on
    warnings.simplefilter("ignore", StarletteDeprecationWarning)
    from starlette.testclient import TestClient

from mmteleop import wire
from mmteleop.console.app.client import ClientError, ScriptedClient
from mmteleop.server.live.app import create_app
from mmteleop.server.live.process import ServerProcess, free_port
from mmteleop.vtime import VirtualClock
from tests.server.live.conftest import SCENARIO, TOKENS, settings_for

OTHER = wire.PROTOCOL_VERSION + 1


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    app = create_app(settings_for(tmp_path, emulate_delays=False, allowed_hosts=["testserver"]),
                     VirtualClock())  # Starlette's client names itself testserver
    with TestClient(app) as c:
        yield c


def test_welcome_names_the_server_version(client: TestClient) -> None:
    with client.websocket_connect("/ws") as ws:
        ws.send_text(json.dumps({"type": "auth", "token": TOKENS["c1"],
                                 "version": wire.PROTOCOL_VERSION}))  # fmt: skip
        hello = ws.receive_json()
    assert hello["type"] == "welcome"
    assert hello["protocol_version"] == wire.PROTOCOL_VERSION


def test_server_refuses_another_version_before_any_command(client: TestClient) -> None:
    """One error frame naming both versions, then close 4426; the console never joins."""
    state = client.app.state.live  # type: ignore[attr-defined]
    joined: list[str] = []
    connect = state.engine.connect
    state.engine.connect = lambda c, *a: (joined.append(c), connect(c, *a))[1]
    with client.websocket_connect("/ws") as ws:
        ws.send_text(json.dumps({"type": "auth", "token": TOKENS["c1"], "version": OTHER}))
        err = ws.receive_json()
        assert err["type"] == "error" and err["code"] == "protocol_version"
        assert "\n" not in err["detail"]
        assert f"client speaks version {OTHER}" in err["detail"]
        assert f"server version {wire.PROTOCOL_VERSION}" in err["detail"]
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
    assert closed.value.code == wire.PROTOCOL_CLOSE
    assert joined == []  # never connected to the engine: nothing it sends is accepted


def test_a_client_without_version_speaks_version_1() -> None:
    frame = wire.CLIENT_FRAME.validate_json('{"type": "auth", "token": "x"}')
    assert isinstance(frame, wire.AuthFrame) and frame.version == 1


async def test_client_refuses_a_server_of_another_version() -> None:
    """A server that welcomes with another version: the client stops with one line."""

    async def handler(ws: ServerConnection) -> None:
        await ws.recv()
        await ws.send(json.dumps({"type": "welcome", "console_id": "c1", "role": "operator",
                                  "t": 0.0, "protocol_version": OTHER}))  # fmt: skip
        await asyncio.sleep(5)

    port = free_port()
    async with serve(handler, "127.0.0.1", port):
        c = ScriptedClient(f"http://127.0.0.1:{port}", "c1", "tok")
        c._warmed = True  # no scenario to warm up: only the handshake is under test
        with pytest.raises(ClientError) as refused:
            await c._session(1.0)
    text = str(refused.value)
    assert "\n" not in text
    assert f"client speaks version {wire.PROTOCOL_VERSION}" in text
    assert f"server version {OTHER}" in text
    assert c.stats.connects == 0 and c.stopping


def test_cli_client_and_server_of_different_versions(tmp_path: Path) -> None:
    """A real server process of another version; ``mmteleop scripted`` prints one line."""
    patched = [sys.executable, "-c",
               f"import sys, mmteleop.wire as w; w.PROTOCOL_VERSION = {OTHER}; "
               "from mmteleop.cli.main import main; sys.argv[0] = 'mmteleop'; main()"]  # fmt: skip
    server = ServerProcess(SCENARIO, tmp_path / "s.sqlite", program=patched)
    try:
        run = subprocess.run(
            [sys.executable, "-m", "mmteleop.cli", "scripted", "--operator", "c1",
             "--server", server.url, "--token", server.tokens["c1"], "--duration", "3"],
            capture_output=True, text=True, timeout=240,
        )  # fmt: skip
    finally:
        server.stop()
    assert run.returncode == 2, run.stderr
    lines = [ln for ln in run.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in run.stderr, run.stderr
    assert f"client speaks version {wire.PROTOCOL_VERSION}" in lines[0]
    assert f"server version {OTHER}" in lines[0]
