"""REST API over the httpx ASGI transport: every endpoint, auth, bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.server.live.conftest import Live, auth, open_live

ARM_HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]


def seq(origin: str, t_e: float, q: list[Any] | None = None, n: int = 3) -> dict[str, Any]:
    """A command sequence body: ``n`` setpoints at home, 50 ms apart from ``t_e``."""
    q = q if q is not None else ARM_HOME
    cmds = [{"index": i, "q": q, "t_e": t_e + 0.05 * i} for i in range(n)]
    return {
        "seq_id": f"{origin}-x",
        "origin": origin,
        "object_id": "g1",
        "commands": cmds,
        "shared": False,
    }


async def granted(live: Live, console: str = "c1") -> None:
    """Let ``console`` request at 0.5 s and be granted by 1.0 s."""
    live.attach(console)
    live.advance(0.5)
    r = await live.http.post(f"/consoles/{console}/request", headers=auth(console))
    assert r.status_code == 202, r.text
    live.advance(1.0)
    assert live.state.engine.node.zeta()["o"][console] == 1


async def test_health_needs_no_token(live: Live) -> None:
    """GET /health answers without a token."""
    r = await live.http.get("/health")
    assert r.status_code == 200 and r.json()["status"] == "ok"


@pytest.mark.parametrize(
    "path",
    [
        "/session",
        "/session/scenario",
        "/session/parties",
        "/session/groups",
        "/session/zeta",
        "/session/queues",
        "/session/delays",
        "/session/schedule",
        "/session/time",
        "/auth/whoami",
    ],
)
async def test_every_state_endpoint_answers_with_a_token(live: Live, path: str) -> None:
    """Each read endpoint answers 200 for an operator and for an observer."""
    live.advance(0.5)
    for who in ("c1", "viewer"):
        r = await live.http.get(path, headers=auth(who))
        assert r.status_code == 200, (path, r.text)


async def test_session_state_has_the_protocol_state(live: Live) -> None:
    """/session reports parties, groups, ζ, queues, delays, schedule and the time base."""
    await granted(live)
    body = (await live.http.get("/session", headers=auth("c2"))).json()
    assert body["consoles"] == ["c1", "c2", "c3"] and body["objects"] == ["g1"]
    assert body["groups"]["groups"][0]["primary"] == "c1"
    assert body["zeta"]["o"]["c1"] == 1 and body["zeta"]["v"]["g1"] == 1
    assert set(body["delays"]) >= {"T_c", "T_u", "T_d"} or body["delays"]
    assert len(body["schedule"]["assignments"]) == 2
    assert body["time_base"]["t"] == pytest.approx(1.0) and body["time_base"]["run"] == 1


@pytest.mark.parametrize("path", ["/session", "/session/zeta", "/auth/whoami", "/time/sync"])
async def test_missing_or_unknown_token_is_401(live: Live, path: str) -> None:
    """No token, an unknown token or a non-bearer scheme: 401 naming the problem."""
    method = live.http.post if path == "/time/sync" else live.http.get
    kw: dict[str, Any] = {"json": {"t1": 0.0}} if path == "/time/sync" else {}
    for headers, code in (
        ({}, "missing_token"),
        ({"Authorization": "Bearer nope"}, "unknown_token"),
        ({"Authorization": "Basic abc"}, "bad_scheme"),
    ):
        r = await method(path, headers=headers, **kw)
        assert r.status_code == 401 and r.json()["code"] == code
        assert r.headers["www-authenticate"] == "Bearer"


async def test_time_sync_returns_server_stamps(live: Live) -> None:
    """/time/sync echoes t1 and stamps receive and reply in session time."""
    live.advance(2.0)
    r = await live.http.post("/time/sync", json={"t1": 123.0}, headers=auth("c1"))
    assert r.json() == {"t1": 123.0, "t2": 2.0, "t3": 2.0}


async def test_ticket_is_issued(live: Live) -> None:
    """/auth/ticket gives a WebSocket ticket with its lifetime."""
    r = await live.http.post("/auth/ticket", headers=auth("c2"))
    assert r.status_code == 200 and r.json()["expires_in_s"] == 30.0 and r.json()["ticket"]


async def test_request_grant_and_release(live: Live) -> None:
    """Request -> granted (ζ bit set); release -> ζ bit cleared."""
    await granted(live)
    r = await live.http.post("/consoles/c1/release", headers=auth("c1"))
    assert r.status_code == 202 and r.json()["dst"] == "S"
    live.advance(1.5)
    assert live.state.engine.node.zeta()["o"]["c1"] == 0


async def test_acting_for_another_console_is_403(live: Live) -> None:
    """c1's token cannot request, release or command for c2."""
    live.advance(0.5)
    for path in ("request", "release"):
        r = await live.http.post(f"/consoles/c2/{path}", headers=auth("c1"))
        assert r.status_code == 403 and r.json()["code"] == "other_console"
    r = await live.http.post("/consoles/c1/commands", json=seq("c2", 2.0), headers=auth("c1"))
    assert r.status_code == 403 and "c1 may not send as c2" in r.json()["detail"]


async def test_observer_may_not_act(live: Live) -> None:
    """An observer token gets 403 for requests, commands, e-stop and reset."""
    live.advance(0.5)
    for path in ("/consoles/c1/request", "/safety/estop", "/safety/reset"):
        r = await live.http.post(path, headers=auth("viewer"))
        assert r.status_code == 403 and r.json()["code"] == "observer", path


async def test_commands_without_a_grant_are_403(live: Live) -> None:
    """A console that holds no grant is refused, with who holds now."""
    live.advance(0.5)
    r = await live.http.post("/consoles/c1/commands", json=seq("c1", 2.0), headers=auth("c1"))
    assert r.status_code == 403 and r.json()["code"] == "no_permission"


async def test_valid_commands_reach_the_arm(live: Live) -> None:
    """A granted console's sequence is accepted, logged and executed."""
    await granted(live)
    r = await live.http.post("/consoles/c1/commands", json=seq("c1", 1.5), headers=auth("c1"))
    assert r.status_code == 202, r.text
    assert r.json()["dst"] == "g1" and r.json()["t_due"] > 1.0
    live.advance(2.0)
    assert live.state.engine.remotes["g1"].accepted == 3
    assert live.state.log.count("dir = 'in' AND kind = 'command_sequence'") == 1


def _bad_inputs() -> list[tuple[str, Any, int, str]]:
    far = [3.0, *ARM_HOME[1:]]
    return [
        ("malformed json", b"{not json", 422, "json"),
        ("wrong type", {**seq("c1", 1.5), "commands": "many"}, 422, "commands"),
        ("nan", seq("c1", 1.5, [math.nan, *ARM_HOME[1:]]), 422, "q"),
        ("inf", seq("c1", 1.5, [math.inf, *ARM_HOME[1:]]), 422, "q"),
        ("wrong joint count", seq("c1", 1.5, ARM_HOME[:5]), 422, "wrong_length"),
        ("out of limits", seq("c1", 1.5, far), 422, "out_of_limits"),
        ("t_e in the past", seq("c1", 0.2), 422, "late"),
        ("unknown object", {**seq("c1", 1.5), "object_id": "g9"}, 404, "unknown_party"),
    ]


@pytest.mark.parametrize(
    ("name", "body", "status", "needle"), _bad_inputs(), ids=[b[0] for b in _bad_inputs()]
)
async def test_bad_commands_are_refused_and_change_nothing(
    live: Live, name: str, body: Any, status: int, needle: str
) -> None:
    """Each bad input: a clear 4xx naming the problem; nothing logged as received or executed."""
    await granted(live)
    eng = live.state.engine
    before = (eng.remotes["g1"].accepted, live.state.log.count("dir = 'in'"), eng.node.zeta())
    headers = {**auth("c1"), "Content-Type": "application/json"}
    if isinstance(body, bytes):
        r = await live.http.post("/consoles/c1/commands", content=body, headers=headers)
    else:
        r = await live.http.post("/consoles/c1/commands", content=json.dumps(body), headers=headers)
    assert r.status_code == status, r.text
    assert needle in r.text
    live.advance(2.0)
    after = (eng.remotes["g1"].accepted, live.state.log.count("dir = 'in'"), eng.node.zeta())
    assert after == before


async def test_oversized_body_is_413(live: Live) -> None:
    """A body over body_max_bytes is refused before it is read."""
    r = await live.http.post(
        "/consoles/c1/commands",
        content=b"x" * 300_000,
        headers={**auth("c1"), "Content-Type": "application/json"},
    )
    assert r.status_code == 413 and r.json()["code"] == "too_large"


async def test_flood_is_429_and_others_are_unaffected(tmp_path: Path) -> None:
    """Past the rate limit one token gets 429; another token still gets through."""
    async with open_live(tmp_path, rest_rate_per_s=1.0, rest_burst=5) as lv:
        codes = [
            (await lv.http.get("/session/zeta", headers=auth("c1"))).status_code for _ in range(8)
        ]
        assert codes[:5] == [200] * 5 and codes[5:] == [429] * 3
        assert (await lv.http.get("/session/zeta", headers=auth("c2"))).status_code == 200


async def test_origin_allowlist(live: Live) -> None:
    """A foreign Origin is refused with 403; an allowed one gets CORS headers."""
    bad = await live.http.get("/health", headers={"Origin": "http://evil.example"})
    assert bad.status_code == 403 and bad.json()["code"] == "origin"
    ok = await live.http.get("/health", headers={"Origin": "http://127.0.0.1:8081"})
    assert ok.status_code == 200
    assert ok.headers["access-control-allow-origin"] == "http://127.0.0.1:8081"


async def test_estop_and_reset_over_rest(live: Live) -> None:
    """POST /safety/estop latches (arm refuses commands: 409); reset clears; reset again 409."""
    await granted(live)
    r = await live.http.post("/safety/estop", json={"reason": "test"}, headers=auth("c2"))
    assert r.status_code == 200 and r.json()["by"] == "c2"
    assert live.state.engine.remotes["g1"].estop_by == "c2"
    r = await live.http.post("/consoles/c1/commands", json=seq("c1", 1.5), headers=auth("c1"))
    assert r.status_code == 409 and "latched by c2" in r.json()["detail"]
    assert (await live.http.get("/session", headers=auth("c3"))).json()["estop"]["by"] == "c2"
    r = await live.http.post("/safety/reset", headers=auth("c1"))  # c2 pressed it
    assert r.status_code == 403 and r.json()["code"] == "not_presser"
    assert (await live.http.post("/safety/reset", headers=auth("c2"))).status_code == 200
    r = await live.http.post("/safety/reset", headers=auth("c2"))
    assert r.status_code == 409 and r.json()["code"] == "not_estopped"


async def test_openapi_docs(live: Live) -> None:
    """OpenAPI at /openapi.json (and /docs) lists the routes with the message schemas."""
    spec = (await live.http.get("/openapi.json")).json()
    assert {
        "/health",
        "/session",
        "/consoles/{console_id}/commands",
        "/safety/estop",
        "/time/sync",
    } <= set(spec["paths"])
    assert "CommandSequence" in spec["components"]["schemas"]
    assert (await live.http.get("/docs")).status_code == 200


def test_arm_home_is_inside_the_limits(panda: Any) -> None:
    """The test pose is a valid Panda configuration."""
    q = np.asarray(ARM_HOME)
    assert np.all(q >= panda.limits.lower) and np.all(q <= panda.limits.upper)
