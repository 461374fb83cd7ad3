"""Tokens revoked and reissued while the session runs (server/live/routes/tokens.py),
against a real server process, through ``mmteleop token`` and the REST API."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from mmteleop import wire
from mmteleop.server.live.process import ServerProcess
from mmteleop.server.live.routes.tokens import REVOKED_CLOSE
from tests.server.live.conftest import SCENARIO


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    tmp = tmp_path_factory.mktemp("tokens")
    srv = ServerProcess(SCENARIO, tmp / "s.sqlite", "--no-emulate",
                        env={"MMTELEOP_SUPERVISORS": '["supervisor"]'})  # fmt: skip
    try:
        yield srv
    finally:
        srv.stop()


def _cli(server: ServerProcess, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "mmteleop.cli", "token", *args, "--server", server.url,
         "--token-file", str(server.token_file)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip


def _whoami(server: ServerProcess, token: str) -> int:
    r = httpx.get(server.url + "/auth/whoami", headers={"Authorization": f"Bearer {token}"})
    return r.status_code


async def _join(server: ServerProcess, token: str) -> tuple[object, dict[str, object]]:
    ws = await connect(server.url.replace("http", "ws") + "/ws")
    await ws.send(json.dumps({"type": "auth", "token": token, "version": wire.PROTOCOL_VERSION}))
    return ws, json.loads(await ws.recv())


async def test_revoke_closes_the_sockets_and_refuses_the_token(server: ServerProcess) -> None:
    old = server.tokens["c2"]
    ticket = httpx.post(server.url + "/auth/ticket", headers=server.headers("c2")).json()["ticket"]
    ws, hello = await _join(server, old)
    assert hello["type"] == "welcome"

    run = _cli(server, "revoke", "c2")
    assert run.returncode == 0, run.stderr
    answer = json.loads(run.stdout)
    assert answer["party"] == "c2" and answer["sockets_closed"] == 1 and "token" not in answer

    with pytest.raises(ConnectionClosed) as closed:  # the open socket is closed by the server
        while True:
            await asyncio.wait_for(ws.recv(), 20.0)  # type: ignore[attr-defined]
    assert closed.value.rcvd is not None and closed.value.rcvd.code == REVOKED_CLOSE

    assert _whoami(server, old) == 401  # REST
    ws2, refused = await _join(server, old)  # a new socket
    assert refused["type"] == "error" and refused["code"] == "unknown_token"
    await ws2.close()  # type: ignore[attr-defined]
    async with connect(server.url.replace("http", "ws") + "/ws") as ws3:  # the old ticket
        await ws3.send(json.dumps({"type": "auth", "ticket": ticket}))
        assert json.loads(await ws3.recv())["code"] == "unknown_ticket"
    assert "c2" not in json.loads(server.token_file.read_text())
    assert _whoami(server, server.tokens["c1"]) == 200  # the others are untouched


async def test_reissue_gives_a_new_token(server: ServerProcess) -> None:
    before = server.tokens["c3"]
    run = _cli(server, "reissue", "c3")
    assert run.returncode == 0, run.stderr
    new = json.loads(run.stdout)["token"]
    assert new != before
    assert _whoami(server, before) == 401
    assert _whoami(server, new) == 200
    assert json.loads(server.token_file.read_text())["c3"]["token"] == new
    ws, hello = await _join(server, new)
    assert hello["type"] == "welcome" and hello["console_id"] == "c3"
    await ws.close()  # type: ignore[attr-defined]


def test_only_a_supervisor_may_revoke(server: ServerProcess) -> None:
    r = httpx.post(server.url + "/tokens/c3/revoke", headers=server.headers("c1"))
    assert r.status_code == 403 and "only a supervisor" in r.text
    r = httpx.post(server.url + "/tokens/nobody/revoke", headers=server.headers("supervisor"))
    assert r.status_code == 404 and "nobody" in r.text
    assert _whoami(server, server.tokens["c1"]) == 200


def test_cli_refusal_is_one_line(server: ServerProcess) -> None:
    run = _cli(server, "revoke", "nobody")
    assert run.returncode == 2
    lines = [ln for ln in run.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "404" in lines[0] and "nobody" in lines[0], run.stderr


def test_a_resumed_session_keeps_the_revocations(tmp_path: Path) -> None:
    """After revoke c2 / reissue c3, a restart on the same log keeps c3's new token and
    gives c2 a fresh one; neither old token is accepted."""
    env = {"MMTELEOP_SUPERVISORS": '["supervisor"]'}
    log = tmp_path / "s.sqlite"
    first = ServerProcess(SCENARIO, log, "--no-emulate", env=env)
    try:
        old = dict(first.tokens)
        assert _cli(first, "revoke", "c2").returncode == 0
        run = _cli(first, "reissue", "c3")
        assert run.returncode == 0, run.stderr
        new_c3 = json.loads(run.stdout)["token"]
    finally:
        first.stop()
    again = ServerProcess(SCENARIO, log, "--no-emulate", env=env)
    try:
        assert again.tokens["c3"] == new_c3
        assert again.tokens["c2"] not in (old["c2"], new_c3)
        assert _whoami(again, old["c2"]) == 401 and _whoami(again, old["c3"]) == 401
        assert _whoami(again, new_c3) == 200 and _whoami(again, again.tokens["c2"]) == 200
        assert again.tokens["c1"] == old["c1"]  # the others' tokens are kept
    finally:
        again.stop()
