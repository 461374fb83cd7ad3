"""The mediation server answers only under its own names (DNS rebinding).

A page of another site can make the operator's browser reach the server under a
name of its own (evil.example resolving to 127.0.0.1): its requests then carry
``Host: evil.example:8000``, and before this check a valid token got 200 on every
path. Now any request whose ``Host`` the server does not serve gets 403 ``host``,
before its token, body or upgrade is looked at.
"""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from mmteleop.hosts import host_allowed
from mmteleop.scenarios.schema.config import resolve_scenario
from mmteleop.server.live.process import ServerProcess
from tests.server.live.conftest import auth, open_live

FOREIGN = ("evil.example:8000", "evil.example", "127.0.0.1.evil.example:8000", "",
           "127.0.0.1:notaport", "10.0.0.5:8000")  # fmt: skip


def test_the_rule_alone() -> None:
    none: frozenset[str] = frozenset()
    for own in ("127.0.0.1:8000", "localhost:8000", "[::1]:8000", "LOCALHOST:8000"):
        assert host_allowed(own, "127.0.0.1", 8000, none), own
    # a loopback name on another port: a tunnel or proxy on this machine (no site names it)
    assert host_allowed("127.0.0.1:9000", "127.0.0.1", 8000, none)
    assert host_allowed("127.0.0.2:8000", "10.0.0.5", 8000, none)
    assert host_allowed("10.0.0.5:8000", "10.0.0.5", 8000, none)  # the bind address
    for bad in FOREIGN:
        assert not host_allowed(bad, "127.0.0.1", 8000, none), bad
    assert not host_allowed(None, "127.0.0.1", 8000, none)
    assert host_allowed("teleop.example.org", "127.0.0.1", 8000,
                        frozenset({"teleop.example.org"}))  # fmt: skip


@pytest.mark.asyncio
async def test_a_foreign_host_is_refused_on_every_path_even_with_a_token(tmp_path: Path) -> None:
    async with open_live(tmp_path) as live:
        for path in ("/session", "/session/delays", "/health", "/", "/docs", "/openapi.json"):
            for host in FOREIGN:
                r = await live.http.get(path, headers={**auth("c1"), "Host": host})
                assert r.status_code == 403, (path, host, r.status_code)
                assert r.json()["code"] == "host" and "Host" in r.json()["detail"]
            r = await live.http.get(path, headers={**auth("c1"), "Host": "localhost:8000"})
            assert r.status_code == 200, (path, r.text)
        r = await live.http.post("/control/request", json={"console": "c1"},
                                 headers={**auth("c1"), "Host": "evil.example:8000"})  # fmt: skip
        assert r.status_code == 403
        assert live.state.engine.counts["in"] == 0  # nothing reached the engine


@pytest.mark.asyncio
async def test_a_proxy_name_is_served_once_configured(tmp_path: Path) -> None:
    """Behind nginx the server sees the public name: allowed as an origin's host, or
    listed in ``allowed_hosts``; nothing else is."""
    async with open_live(tmp_path, allowed_origins=["https://teleop.example.org"],
                         allowed_hosts=["10.0.0.5:8000"]) as live:  # fmt: skip
        for host, code in (("teleop.example.org", 200), ("10.0.0.5:8000", 200),
                           ("teleop.example.org:8443", 403), ("evil.example", 403)):  # fmt: skip
            r = await live.http.get("/session", headers={**auth("c1"), "Host": host})
            assert r.status_code == code, (host, r.text)


def test_a_real_server_refuses_a_foreign_host_on_http_and_websocket(tmp_path: Path) -> None:
    srv = ServerProcess(resolve_scenario("paper/group4"), tmp_path / "r.sqlite")
    try:
        token = next(iter(srv.tokens.values()))
        with httpx.Client(base_url=srv.url, timeout=10) as http:
            own = http.get("/session", headers={"Authorization": f"Bearer {token}"})
            assert own.status_code == 200
            bad = http.get("/session", headers={"Authorization": f"Bearer {token}",
                                                "Host": f"evil.example:{srv.port}"})  # fmt: skip
            assert bad.status_code == 403 and bad.json()["code"] == "host"
            assert http.get("/health", headers={"Host": "evil.example"}).status_code == 403
            upgrade = {"Host": f"evil.example:{srv.port}", "Connection": "Upgrade",
                       "Upgrade": "websocket", "Sec-WebSocket-Version": "13",
                       "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ=="}  # fmt: skip
            assert http.get("/ws", headers=upgrade).status_code == 403
    finally:
        srv.stop()
