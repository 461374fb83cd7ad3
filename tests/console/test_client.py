"""The scripted client without a server (mmteleop.console.app.client).

A fake WebSocket stands in for the server: it answers the ``auth`` frame, stamps each
``sync`` with a server clock 100 s ahead of the client's (1 s each way), and hands
frames to the client's reader at chosen client-clock instants. Nothing opens a
socket. What the module's theory of operation promises is checked: ``now`` is the
client's clock plus the NTP offset ``((t2 - t1) + (t3 - t4)) / 2``, deliveries that
come before the clock is known are handled at the session time they arrived (not at
the end of the time sync), a kept ``delay_probe`` is not answered, and a refusal or a
protocol mismatch in the server's first frame ends the client with the reason.
"""

from __future__ import annotations

import asyncio
import json
import ssl
from typing import Any

import pytest

from mmteleop.console.app import client as client_mod
from mmteleop.console.app.client import ClientError, ScriptedClient, ws_url
from mmteleop.errors import MMTeleopError
from mmteleop.messages import BaseMessage, DelayProbe, GroupTable, encode
from mmteleop.wire import PROTOCOL_VERSION

OFFSET_S = 100.0  # the server's clock minus the client's [s]
ONE_WAY_S = 1.0  # each way of a sync exchange [s]
T_EARLY = 5.0  # [s] client clock when the early deliveries arrive
SYNC_S = 8 * 2 * ONE_WAY_S  # [s] the client clock the eight sync exchanges take


class Clock:
    """The client's clock, moved by the fake socket."""

    def __init__(self, t: float) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class FakeSocket:
    """The server's side of one connection (answers ``sync``, replays frames)."""

    def __init__(self, clock: Clock, first: dict[str, Any], frames: list[dict[str, Any]]):
        self.clock = clock
        self.first = first
        self.inbox: asyncio.Queue[tuple[float, str]] = asyncio.Queue()
        for f in frames:
            self.inbox.put_nowait((T_EARLY, json.dumps(f)))
        self.sent: list[dict[str, Any]] = []

    async def __aenter__(self) -> FakeSocket:
        return self

    async def __aexit__(self, *exc: object) -> None:
        return None

    async def send(self, text: str) -> None:
        frame = json.loads(text)
        self.sent.append(frame)
        if frame["type"] == "sync":
            t1 = frame["t1"]
            t2 = t1 + ONE_WAY_S + OFFSET_S
            reply = {"type": "sync_reply", "t1": t1, "t2": t2, "t3": t2}
            self.inbox.put_nowait((t1 + 2 * ONE_WAY_S, json.dumps(reply)))

    async def recv(self) -> str:
        return json.dumps(self.first)

    def __aiter__(self) -> FakeSocket:
        return self

    async def __anext__(self) -> str:
        at, raw = await self.inbox.get()
        self.clock.t = max(self.clock.t, at)
        return raw


class RecordingAgent:
    """Stands in for the ConsoleAgent: records what it is handed, and when."""

    def __init__(self, refuse: bool = False) -> None:
        self.handled: list[tuple[str, str, float]] = []
        self.refuse = refuse
        self.resends = 0

    def handle(self, msg: BaseMessage, src: str, now: float) -> list[tuple[str, BaseMessage]]:
        if self.refuse:
            raise MMTeleopError("stamps from before a restart")
        self.handled.append((msg.kind, src, now))  # type: ignore[attr-defined]
        return []

    def next_timer(self) -> float:
        return float("inf")

    def on_timer(self, now: float) -> list[tuple[str, BaseMessage]]:
        return []


def welcome() -> dict[str, Any]:
    return {"type": "welcome", "protocol_version": PROTOCOL_VERSION}


def deliver(msg: BaseMessage, src: str) -> dict[str, Any]:
    return {"type": "deliver", "src": src, "msg": json.loads(encode(msg))}


def table() -> GroupTable:
    return GroupTable(subtask_index=0, t_start=0.0, t_end=100.0, groups=[])


def probe() -> DelayProbe:
    return DelayProbe(sender="c2", receiver="c1", probe_id=1, t_send=OFFSET_S + T_EARLY - 0.5)


def session(
    monkeypatch: pytest.MonkeyPatch,
    first: dict[str, Any],
    frames: list[dict[str, Any]],
    agent: RecordingAgent,
) -> tuple[ScriptedClient, FakeSocket]:
    """One session of a client on the fake socket, until the scenario's end (at once)."""
    clock = Clock(T_EARLY)
    ws = FakeSocket(clock, first, frames)
    monkeypatch.setattr(client_mod, "connect", lambda *a, **k: ws)
    c = ScriptedClient("http://127.0.0.1:9", "c1", "tok")
    c.clock = clock
    c._warmed = True  # nothing to compile here
    c.agent = agent  # type: ignore[assignment]

    async def go() -> None:
        # the 8 sync exchanges take 2 s each: the session ends as soon as they are done
        await c._session(end=OFFSET_S + T_EARLY + SYNC_S - 1e-6)

    asyncio.run(asyncio.wait_for(go(), 10.0))
    return c, ws


def test_the_offset_is_the_ntp_estimate_and_now_uses_it(monkeypatch: pytest.MonkeyPatch) -> None:
    agent = RecordingAgent()
    c, ws = session(monkeypatch, welcome(), [], agent)
    assert [f["type"] for f in ws.sent][:2] == ["auth", "sync"]
    assert sum(f["type"] == "sync" for f in ws.sent) == 8
    assert c.stats.offset_s == pytest.approx(OFFSET_S)
    assert c.stats.sync_error_s == pytest.approx(ONE_WAY_S)  # half the round trip
    now = c.now()
    assert now == pytest.approx(c.clock() + OFFSET_S)
    c.clock.t -= 1.0  # type: ignore[attr-defined]  # the local clock steps back
    assert c.now() == now  # session time never goes backwards


def test_early_deliveries_are_handled_at_their_arrival_time(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The table that came before the clock was known is handled at the session time
    it arrived (client clock 5 s + offset), not when the 16 s of sync exchanges ended;
    a probe kept meanwhile is not answered (its echo would misreport the delay)."""
    agent = RecordingAgent()
    frames = [deliver(table(), "S"), deliver(probe(), "c2")]
    c, _ = session(monkeypatch, welcome(), frames, agent)
    assert agent.handled == [("group_table", "S", pytest.approx(T_EARLY + OFFSET_S))]
    assert c.now() == pytest.approx(T_EARLY + OFFSET_S + SYNC_S)
    assert c.stats.received == {"group_table": 1, "delay_probe": 1}


def test_a_delivery_the_agent_refuses_is_reported_not_fatal(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    c, _ = session(monkeypatch, welcome(), [deliver(table(), "S")], RecordingAgent(refuse=True))
    assert list(c.stats.errors) == [
        {"type": "agent", "kind": "group_table", "detail": "stamps from before a restart"}
    ]
    assert c.stats.error_count == 1
    assert c.stats.connects == 1


@pytest.mark.parametrize(
    ("first", "match"),
    [
        ({"type": "error", "detail": "unknown token"}, "refused the connection: unknown token"),
        ({"type": "hello"}, "server refused the connection"),
        ({"type": "welcome", "protocol_version": PROTOCOL_VERSION + 1}, "protocol"),
    ],
)
def test_a_bad_first_frame_ends_the_client_with_the_reason(
    monkeypatch: pytest.MonkeyPatch, first: dict[str, Any], match: str
) -> None:
    agent = RecordingAgent()
    with pytest.raises(ClientError, match=match):
        session(monkeypatch, first, [deliver(table(), "S")], agent)
    assert agent.handled == []


def test_now_before_any_sync_is_a_clear_error() -> None:
    c = ScriptedClient("http://127.0.0.1:9", "c1", "tok")
    with pytest.raises(ClientError, match="clock is not known yet"):
        c.now()


@pytest.mark.parametrize(
    ("url", "ws"),
    [("http://127.0.0.1:8000", "ws://127.0.0.1:8000/ws"),
     ("https://127.0.0.1:8443/", "wss://127.0.0.1:8443/ws")],
)  # fmt: skip
def test_ws_url(url: str, ws: str) -> None:
    assert ws_url(url) == ws


def test_ws_url_refuses_another_scheme() -> None:
    with pytest.raises(ClientError, match="must start with http:// or https://, got 'ftp://h'"):
        ws_url("ftp://h")


@pytest.mark.parametrize("url", ["http://127.0.0.1:9", "https://127.0.0.1:9"])
def test_rest_calls_reuse_one_tls_context(monkeypatch: pytest.MonkeyPatch, url: str) -> None:
    """Each REST call (``GET /health`` once a second per console) makes an httpx client.
    Given no context, httpx built one and loaded its CA bundle for every client: 20-55
    ms on the console's loop, once per call (measured on this host). The client builds
    its context once; making clients loads no CA store again."""
    loads = 0
    real = ssl.SSLContext.load_verify_locations

    def counting(self: ssl.SSLContext, *args: Any, **kwargs: Any) -> None:
        nonlocal loads
        loads += 1
        real(self, *args, **kwargs)

    c = ScriptedClient(url, "c1", "token")
    monkeypatch.setattr(ssl.SSLContext, "load_verify_locations", counting)

    async def make_clients() -> None:
        for _ in range(5):
            async with c.http():
                pass

    asyncio.run(make_clients())
    assert loads == 0
