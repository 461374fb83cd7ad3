"""The WebSocket endpoint (Starlette test client): auth, origin, frames, bad input, floods."""

from __future__ import annotations

import contextlib
import json
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from starlette.exceptions import StarletteDeprecationWarning
from starlette.websockets import WebSocketDisconnect

with warnings.catch_warnings():  # Starlette 1.x prefers httpx2; httpx is what we depend on
    warnings.simplefilter("ignore", StarletteDeprecationWarning)
    from starlette.testclient import TestClient

from mmteleop.server.live.app import create_app
from mmteleop.vtime import VirtualClock
from tests.server.live.conftest import TOKENS, auth, settings_for

HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    """The app without emulated delays (deliveries happen at once), virtual clock at 0.5 s."""
    clock = VirtualClock()
    app = create_app(
        settings_for(tmp_path, emulate_delays=False, ws_burst=50, ws_rate_per_s=10.0,
                     allowed_hosts=["testserver"]), clock  # Starlette's client name
    )
    with TestClient(app) as c:
        clock.advance_to(0.5)
        c.portal.call(app.state.live.engine.pump, 0.5)  # type: ignore[union-attr]
        yield c


_OPEN: list[contextlib.ExitStack] = []


@pytest.fixture(autouse=True)
def _close_sockets(client: TestClient) -> Iterator[None]:
    """Sockets opened by :func:`login` are closed before the client shuts down."""
    stack = contextlib.ExitStack()
    _OPEN.append(stack)
    with stack:
        yield
    _OPEN.remove(stack)


def login(client: TestClient, console: str, **kw: Any) -> Any:
    ws = _OPEN[-1].enter_context(client.websocket_connect("/ws", **kw))
    ws.send_text(json.dumps({"type": "auth", "token": TOKENS[console]}))
    hello = ws.receive_json()
    assert hello["type"] == "welcome" and hello["console_id"] == console
    return ws


def until(ws: Any, pred: Any, n: int = 50) -> dict[str, Any]:
    """The first frame that satisfies ``pred``."""
    for _ in range(n):
        f = ws.receive_json()
        if pred(f):
            return f
    raise AssertionError("frame not seen")


def send(ws: Any, dst: str, msg: dict[str, Any], id: int = 1) -> None:
    ws.send_text(json.dumps({"type": "send", "dst": dst, "id": id, "msg": msg}))


def test_first_frame_token_auth_and_group_table(client: TestClient) -> None:
    """Auth by first frame; the welcome has the time base; the group table follows."""
    ws = login(client, "c1")
    table = until(ws, lambda f: f["type"] == "deliver" and f["msg"]["kind"] == "group_table")
    assert table["src"] == "S"


@pytest.mark.parametrize(
    ("frame", "code"),
    [
        ({"type": "auth", "token": "wrong"}, "unknown_token"),
        ({"type": "auth"}, "missing_token"),
        ({"type": "sync", "t1": 0.0}, "auth_required"),
        ({"type": "auth", "ticket": "made-up"}, "unknown_ticket"),
    ],
)
def test_bad_auth_is_refused_with_4401(
    client: TestClient, frame: dict[str, Any], code: str
) -> None:
    """Unknown/missing token or ticket, or no auth frame first: error frame, close 4401."""
    with client.websocket_connect("/ws") as ws:
        ws.send_text(json.dumps(frame))
        err = ws.receive_json()
        assert err["type"] == "error" and err["code"] == code and err["status"] == 401
        with pytest.raises(WebSocketDisconnect) as exc:
            ws.receive_json()
        assert exc.value.code == 4401


def test_ticket_auth_is_single_use(client: TestClient) -> None:
    """A ticket from POST /auth/ticket authenticates once."""
    ticket = client.post("/auth/ticket", headers=auth("c2")).json()["ticket"]
    with client.websocket_connect("/ws") as ws:
        ws.send_text(json.dumps({"type": "auth", "ticket": ticket}))
        assert ws.receive_json()["console_id"] == "c2"
    with client.websocket_connect("/ws") as ws:
        ws.send_text(json.dumps({"type": "auth", "ticket": ticket}))
        assert ws.receive_json()["code"] == "unknown_ticket"


def test_foreign_origin_is_refused(client: TestClient) -> None:
    """A browser Origin not on the allowlist cannot open the socket."""
    with (
        pytest.raises(WebSocketDisconnect) as exc,
        client.websocket_connect("/ws", headers={"Origin": "http://evil.example"}),
    ):
        pass
    assert exc.value.code == 4403


def test_sync_exchange(client: TestClient) -> None:
    """A sync frame is answered with the server's receive and reply stamps."""
    ws = login(client, "c3")
    ws.send_text(json.dumps({"type": "sync", "t1": 42.0}))
    reply = until(ws, lambda f: f["type"] == "sync_reply")
    assert reply["t1"] == 42.0 and reply["t2"] == 0.5 and reply["t3"] == 0.5


BAD_FRAMES = [
    ("not json", "{oops", "malformed", None),
    ("unknown frame type", json.dumps({"type": "shout"}), "malformed", None),
    ("wrong type", json.dumps({"type": "send", "dst": "S", "msg": "hello"}), "malformed", "msg"),
    (
        "unknown kind",
        json.dumps({"type": "send", "dst": "S", "msg": {"kind": "boom"}}),
        "malformed",
        "kind",
    ),
    (
        "nan",
        '{"type": "send", "dst": "g1", "msg": {"kind": "command_sequence", "seq_id": "a", '
        '"origin": "c1", "object_id": "g1", "shared": false, "commands": [{"index": 0, '
        '"t_e": 9.0, "q": [NaN, 0, 0, 0, 0, 0, 0]}]}}',
        "malformed",
        "commands[0].q[0]",
    ),
    (
        "unknown party",
        json.dumps(
            {
                "type": "send",
                "dst": "zz",
                "msg": {"kind": "release", "console_id": "c1", "group_id": "G1", "t_s": 1.0},
            }
        ),
        "unknown_party",
        "dst",
    ),
    (
        "forbidden kind",
        json.dumps(
            {
                "type": "send",
                "dst": "g1",
                "msg": {
                    "kind": "permission",
                    "object_id": "g1",
                    "consoles": ["c1"],
                    "t_s": 1.0,
                    "serial": 99,
                },
            }
        ),
        "forbidden_kind",
        None,
    ),
    (
        "for another console",
        json.dumps(
            {
                "type": "send",
                "dst": "S",
                "msg": {"kind": "delay_row", "console_id": "c2", "t_m": 1.0},
            }
        ),
        "other_console",
        "console_id",
    ),
    (
        "wrong joint count",
        json.dumps(
            {
                "type": "send",
                "dst": "g1",
                "msg": {
                    "kind": "command_sequence",
                    "seq_id": "a",
                    "origin": "c1",
                    "object_id": "g1",
                    "shared": False,
                    "commands": [{"index": 0, "t_e": 9.0, "q": [0.0, 0.1]}],
                },
            }
        ),
        "wrong_length",
        "commands[0].q",
    ),
    (
        "out of limits",
        json.dumps(
            {
                "type": "send",
                "dst": "g1",
                "msg": {
                    "kind": "command_sequence",
                    "seq_id": "a",
                    "origin": "c1",
                    "object_id": "g1",
                    "shared": False,
                    "commands": [{"index": 0, "t_e": 9.0, "q": [9.0, *HOME[1:]]}],
                },
            }
        ),
        "out_of_limits",
        "commands[0].q[0]",
    ),
    (
        "t_e in the past",
        json.dumps(
            {
                "type": "send",
                "dst": "g1",
                "msg": {
                    "kind": "command_sequence",
                    "seq_id": "a",
                    "origin": "c1",
                    "object_id": "g1",
                    "shared": False,
                    "commands": [{"index": 0, "t_e": 0.1, "q": HOME}],
                },
            }
        ),
        "late",
        "commands[0].t_e",
    ),
    (
        "no permission",
        json.dumps(
            {
                "type": "send",
                "dst": "g1",
                "msg": {
                    "kind": "command_sequence",
                    "seq_id": "a",
                    "origin": "c1",
                    "object_id": "g1",
                    "shared": False,
                    "commands": [{"index": 0, "t_e": 9.0, "q": HOME}],
                },
            }
        ),
        "no_permission",
        None,
    ),
    (
        "oversized",
        json.dumps({"type": "send", "dst": "S", "msg": {"kind": "x" * 300_000}}),
        "too_large",
        None,
    ),
]


@pytest.mark.parametrize(
    ("name", "raw", "code", "field"), BAD_FRAMES, ids=[b[0] for b in BAD_FRAMES]
)
def test_bad_frames_get_an_error_frame_and_change_nothing(
    client: TestClient, name: str, raw: str, code: str, field: str | None
) -> None:
    """Each bad frame: an error frame naming the problem; the socket stays usable."""
    state = client.app.state.live  # type: ignore[attr-defined]
    ws = login(client, "c1")
    n_in = state.log.count("dir = 'in'")
    ws.send_text(raw)
    err = until(ws, lambda f: f["type"] == "error")
    assert err["code"] == code, err
    if field is not None:
        assert err["field"] == field, err
    assert state.log.count("dir = 'in'") == n_in
    state.log.flush()  # a refusal is committed with the next flush (the driver's, live)
    assert state.log.count("dir = 'reject'") >= 1
    ws.send_text(json.dumps({"type": "sync", "t1": 1.0}))  # still open and answering
    assert until(ws, lambda f: f["type"] == "sync_reply")["t1"] == 1.0


def test_good_message_is_acked_after_logging(client: TestClient) -> None:
    """A valid request is logged, acknowledged, and answered by S (grant)."""
    state = client.app.state.live  # type: ignore[attr-defined]
    ws = login(client, "c1")
    send(
        ws,
        "S",
        {
            "kind": "operation_request",
            "console_id": "c1",
            "group_id": "G1",
            "object_ids": ["g1"],
            "t_s": 0.5,
        },
        id=7,
    )
    grant = until(ws, lambda f: f["type"] == "deliver" and f["msg"]["kind"] == "grant")
    ack = until(ws, lambda f: f["type"] == "ack")
    assert ack["id"] == 7 and grant["msg"]["console_id"] == "c1"
    assert state.log.count("dir = 'in' AND kind = 'operation_request'") == 1


def test_observer_may_connect_but_not_send(client: TestClient) -> None:
    """An observer's socket is refused any send with 403 observer."""
    with client.websocket_connect("/ws") as ws:
        ws.send_text(json.dumps({"type": "auth", "token": TOKENS["viewer"]}))
        assert ws.receive_json()["role"] == "observer"
        send(ws, "S", {"kind": "release", "console_id": "c1", "group_id": "G1", "t_s": 1.0})
        err = ws.receive_json()
        assert err["code"] == "observer" and err["status"] == 403


def test_flood_is_rate_limited_and_others_unaffected(client: TestClient) -> None:
    """Past the burst, frames are dropped with rate_limited errors; another console is fine."""
    ws = login(client, "c1")
    for i in range(80):
        ws.send_text(json.dumps({"type": "sync", "t1": float(i)}))
    frames = [ws.receive_json() for _ in range(80)]
    assert sum(f["type"] == "sync_reply" for f in frames if "t1" in f) <= 51
    assert any(f.get("code") == "rate_limited" for f in frames)
    ws2 = login(client, "c2")
    ws2.send_text(json.dumps({"type": "sync", "t1": 5.0}))
    assert until(ws2, lambda f: f["type"] == "sync_reply")["t1"] == 5.0


def test_estop_frame_reaches_every_console(client: TestClient) -> None:
    """An e-stop from c2's socket is announced to c1 and c2 with who pressed it."""
    ws1 = login(client, "c1")
    ws2 = login(client, "c2")
    ws2.send_text(json.dumps({"type": "estop", "reason": "hand in cell"}))
    for ws in (ws1, ws2):
        n = until(ws, lambda f: f["type"] == "notice")
        assert n["event"] == "estop" and n["by"] == "c2" and n["reason"] == "hand in cell"
    ws1.send_text(json.dumps({"type": "reset"}))  # c1 did not press it
    err = until(ws1, lambda f: f["type"] == "error")
    assert err["code"] == "not_presser" and err["status"] == 403
    ws2.send_text(json.dumps({"type": "reset"}))
    assert until(ws1, lambda f: f["type"] == "notice")["event"] == "reset"


def test_second_connection_replaces_the_first(client: TestClient) -> None:
    """Reconnecting with the same token closes the old socket (4409) and resumes."""
    ws1 = login(client, "c3")
    ws2 = login(client, "c3")
    with pytest.raises(WebSocketDisconnect) as exc:
        for _ in range(50):
            ws1.receive_json()
    assert exc.value.code == 4409
    assert until(ws2, lambda f: f["type"] == "deliver" and f["msg"]["kind"] == "group_table")
