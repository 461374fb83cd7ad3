"""Bad input gets a clear 4xx naming what is wrong, never a 500 (issue 12, items 2, 3, 8)."""

from __future__ import annotations

from typing import Any

import pytest

from tests.server.live.conftest import Live, auth


@pytest.mark.parametrize(
    ("body", "field", "needle"),
    [
        ({"object_ids": ["g1", "g1"]}, "body.object_ids", "lists 'g1' twice"),
        ({"object_ids": ["x" * 65]}, "body.object_ids.0", "at most 64 characters"),
        ({"object_ids": ["g1"], "extra": 1}, "body.extra", "Extra inputs"),
    ],
)
async def test_a_bad_request_body_is_422_naming_the_field(
    live: Live, body: dict[str, Any], field: str, needle: str
) -> None:
    live.advance(0.5)
    r = await live.http.post("/consoles/c1/request", json=body, headers=auth("c1"))
    assert r.status_code == 422, r.text
    assert r.json()["field"] == field and needle in r.json()["detail"]
    assert live.state.log.count("dir = 'in'") == 0


ARM_HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]


def _seq(t_e: float, n: int = 3, q: list[Any] | None = None, dt: float = 0.05) -> dict[str, Any]:
    q = q if q is not None else ARM_HOME
    cmds = [{"index": i, "q": q, "t_e": t_e + dt * i} for i in range(n)]
    return {"seq_id": "c1-b", "origin": "c1", "object_id": "g1", "commands": cmds,
            "shared": False}  # fmt: skip


async def _granted(live: Live) -> None:
    live.attach("c1")
    live.advance(0.5)
    r = await live.http.post("/consoles/c1/request", headers=auth("c1"))
    assert r.status_code == 202, r.text
    live.advance(1.0)
    assert live.state.engine.node.zeta()["o"]["c1"] == 1


async def test_no_token_is_401_before_the_body_is_looked_at(live: Live) -> None:
    """Without a token a commanding path answers 401, whatever the body (never 422)."""
    live.advance(0.5)
    for content in (b"{not json", b'{"seq_id": 1}', b""):
        r = await live.http.post("/consoles/c1/commands", content=content,
                                 headers={"Content-Type": "application/json"})  # fmt: skip
        assert r.status_code == 401 and r.json()["code"] == "missing_token", r.text


async def test_a_chunked_body_is_not_read_without_a_token(live: Live) -> None:
    """A streamed body without a token: 401 after reading none of it."""
    pulled = []

    async def chunks():  # type: ignore[no-untyped-def]
        for i in range(1000):
            pulled.append(i)
            yield b"x" * 65536

    r = await live.http.post("/consoles/c1/commands", content=chunks())
    assert r.status_code == 401
    assert len(pulled) <= 1  # httpx may have started the stream; the server read nothing


async def test_a_chunked_body_over_the_limit_is_413_while_streaming(live: Live) -> None:
    """No Content-Length: reading stops at the limit (256 KiB), 413, nothing parsed."""
    pulled = []

    async def chunks():  # type: ignore[no-untyped-def]
        for i in range(800):  # 50 MB if read whole
            pulled.append(i)
            yield b"x" * 65536

    r = await live.http.post("/consoles/c1/commands", content=chunks(), headers=auth("c1"))
    assert r.status_code == 413 and r.json()["code"] == "too_large", r.text
    assert len(pulled) <= 6


@pytest.mark.parametrize(
    ("make", "code", "field"),
    [
        (lambda: _seq(1.5, n=501, dt=0.01), "too_many_commands", "commands"),
        (lambda: _seq(1e300, n=1), "too_far_ahead", "commands[0].t_e"),
        (lambda: _seq(200.0), "too_far_ahead", "commands[2].t_e"),
        (lambda: _seq(1.5, q=[True, *ARM_HOME[1:]]), "malformed", "commands.0.q.0"),
        (lambda: _seq(1.5, q=["0.1", *ARM_HOME[1:]]), "malformed", "commands.0.q.0"),
    ],
)
async def test_client_controlled_sizes_and_times_are_bounded(
    live: Live, make: Any, code: str, field: str
) -> None:
    """Too many commands, a t_e far past the horizon, a non-number joint value: 422."""
    await _granted(live)
    r = await live.http.post("/consoles/c1/commands", json=make(), headers=auth("c1"))
    assert r.status_code == 422 and r.json()["code"] == code, r.text
    assert r.json()["field"].endswith(field), r.text
    assert live.state.engine.remotes["g1"].accepted == 0


async def test_the_rest_rate_limit_bites_at_its_defaults(live: Live) -> None:
    """One token: the default burst (40) passes, then 429; another token still passes."""
    codes = [(await live.http.get("/session/zeta", headers=auth("c1"))).status_code
             for _ in range(45)]  # fmt: skip
    assert codes[:40] == [200] * 40 and set(codes[40:]) == {429}
    assert (await live.http.get("/session/zeta", headers=auth("c2"))).status_code == 200


async def test_bad_token_floods_are_limited_per_address(live: Live) -> None:
    """Past 20 failed attempts from one address: 429 and a closed connection, not 401."""
    bad = {"Authorization": "Bearer guess"}
    codes = [(await live.http.get("/session", headers=bad)).status_code for _ in range(25)]
    assert codes[:20] == [401] * 20 and set(codes[20:]) == {429}
    r = await live.http.get("/session", headers=bad)
    assert r.headers["connection"] == "close" and r.json()["code"] == "auth_rate_limited"
    assert (await live.http.get("/session", headers=auth("c1"))).status_code == 200


async def test_refused_input_is_stored_as_a_bounded_excerpt(tmp_path: Any) -> None:
    """A refusal keeps reason, size, hash and <= reject_raw_bytes; a token's budget ends it."""
    from tests.server.live.conftest import open_live

    async with open_live(tmp_path, reject_raw_bytes=1000, reject_log_bytes=2500) as lv:
        await _granted(lv)
        big = _seq(1.5, n=200)
        big["commands"][0]["q"] = [9.0, *ARM_HOME[1:]]  # out of limits: refused by the guard
        for _ in range(4):
            r = await lv.http.post("/consoles/c1/commands", json=big, headers=auth("c1"))
            assert r.status_code == 422 and r.json()["code"] == "out_of_limits"
        lv.state.log.flush()
        rows = [r.json() for r in lv.state.log.rows("dir = 'reject'")]
        assert len(rows) == 4
        sizes = [len(r["raw"] or "") for r in rows]
        assert sizes == [1000, 1000, 500, 0]
        assert all(r["raw_bytes"] > 10_000 and len(r["raw_sha256"]) == 64 for r in rows)
        assert rows[0]["truncated"] and "raw_dropped" in rows[3]
