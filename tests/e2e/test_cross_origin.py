"""Hostile pages and sockets against a live console (docs/security.md, "Console pages").

One live system (``conftest.live_system``: ``mmteleop server`` on the hand-over
scenario, consoles c1 and c2). Every attack tries what issue 22 reproduced on the
ungated console: register with a camera message, then press c1's "Request control"
(a ``GuiUpdateMessage`` with the button's id). It must be refused at the handshake:

* raw sockets that forge ``Origin``, forge ``Host`` (DNS rebinding) or lack the key
  get an HTTP error and no byte of the scene;
* in chromium, after the operator opened c1's printed URL, a page from another
  origin (``http://evil.example:P``, mapped to 127.0.0.2) opens a WebSocket to the
  console: it errors and closes, never opens, and no message arrives;
* a page under a rebound name (``rebind.example`` -> 127.0.0.1, the console's own
  port) gets 403, and its same-origin socket fails too;
* a listener on another loopback port that the operator's browser visits learns
  nothing of the key (no cookie, no referrer).

No ``operation_request`` from c1 may reach the server's log meanwhile. The last
test is the control: the same press from a socket with the key does reach it, so
the log would have shown any attack that got through.
"""

from __future__ import annotations

import base64
import http.server
import json
import threading
import time
from collections.abc import Iterator
from typing import Any

import msgspec
import pytest
import viser
import websockets
from viser import _messages as vm
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from mmteleop.console.app.viser_app import ConsoleApp
from mmteleop.server.live.sessionlog import open_readonly
from tests.e2e.conftest import CHROMIUM, CHROMIUM_ARGS, LiveSystem, ensure_chromium

EVIL_IP = "127.0.0.2"  # the foreign page's server: another loopback address
SUBPROTOCOL = f"viser-v{viser.__version__}"


def _encode(msg: vm.Message) -> bytes:
    """A client -> server viser message as the browser sends it (msgpack)."""
    return msgspec.msgpack.encode(msg.as_serializable_dict([]))


def attack_messages(app: ConsoleApp) -> list[bytes]:
    """Register like a page (camera), then press "Request control"."""
    assert app.panel is not None
    cam = vm.ViewerCameraMessage(
        (1.0, 0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 1.0, 0.01, 100.0, 480, 640,
        (0.0, 0.0, 0.0), (0.0, 0.0, 1.0),
    )  # fmt: skip
    press = vm.GuiUpdateMessage(app.panel.request_btn._impl.uuid, {"value": True})
    return [_encode(cam), _encode(press)]


def requests_logged(live: LiveSystem, console: str) -> int:
    db = open_readonly(live.server.log)
    try:
        row = db.execute(
            "SELECT COUNT(*) FROM events WHERE dir = 'in' AND src = ? AND kind = ?",
            (console, "operation_request"),
        ).fetchone()
        return int(row[0])
    finally:
        db.close()


def no_request_within(live: LiveSystem, console: str, seconds: float) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if requests_logged(live, console):
            return False
        time.sleep(0.25)
    return True


def _port(app: ConsoleApp) -> int:
    assert app.viser is not None
    return int(app.viser.get_port())


def _key_path(app: ConsoleApp, key: str | None = None) -> str:
    """The WebSocket path viser's client opens for the printed URL (``/k/<key>``)."""
    return f"/k/{app.gate.secret if key is None else key}"


# -- raw sockets ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "case", ["forged Origin", "forged Host (DNS rebinding)", "no key", "wrong key"]
)
def test_forged_raw_sockets_are_refused_with_nothing_sent(
    live_system: LiveSystem, case: str
) -> None:
    app = live_system.apps["c1"]
    port = _port(app)
    own = f"http://127.0.0.1:{port}"
    wrong = _key_path(app, "x" * len(app.gate.secret))
    origin, headers, path, status = {
        "forged Origin": ("http://evil.example", {}, _key_path(app), 403),
        "forged Host (DNS rebinding)": (
            f"http://evil.example:{port}",
            {"Host": f"evil.example:{port}"},
            _key_path(app),
            403,
        ),
        "no key": (own, {}, "/", 401),
        "wrong key": (own, {}, wrong, 401),
    }[case]
    before = app.gate.refused
    with (
        pytest.raises(InvalidStatus) as err,
        connect(
            f"ws://127.0.0.1:{port}{path}",
            origin=websockets.Origin(origin),
            additional_headers=headers,
            subprotocols=[websockets.Subprotocol(SUBPROTOCOL)],
            open_timeout=10,
        ) as ws,
    ):
        cam, press = attack_messages(app)  # what the attacker would do once in
        ws.send(cam)
        time.sleep(0.5)
        ws.send(press)
    resp = err.value.response
    assert resp.status_code == status
    assert b"Request control" not in resp.body and len(resp.body) < 300
    assert app.gate.refused == before + 1
    assert no_request_within(live_system, "c1", 1.0)


# -- chromium --------------------------------------------------------------------------------
ATTACK_PAGE = """<!doctype html><html><body><p>a page from elsewhere</p><script>
const r = window.result = {opened: false, messages: 0, errored: false, closed: false, code: null};
const sends = %(sends)s.map(b => Uint8Array.from(atob(b), c => c.charCodeAt(0)));
const ws = new WebSocket(%(target)s, [%(proto)s]);
ws.binaryType = "arraybuffer";
ws.onopen = () => {  // register (camera), then press "Request control"
  r.opened = true; ws.send(sends[0]); setTimeout(() => ws.send(sends[1]), 500);
};
ws.onmessage = () => { r.messages += 1; };
ws.onerror = () => { r.errored = true; };
ws.onclose = (e) => { r.closed = true; r.code = e.code; };
</script></body></html>"""


def attack_page(target: str, sends: list[bytes]) -> str:
    return ATTACK_PAGE % {
        "sends": json.dumps([base64.b64encode(m).decode() for m in sends]),
        "target": json.dumps(target),
        "proto": json.dumps(SUBPROTOCOL),
    }


@pytest.fixture(scope="module")
def evil_site(live_system: LiveSystem) -> Iterator[str]:
    """``http://127.0.0.2:P/``: a page whose script attacks c1's console socket."""
    app = live_system.apps["c1"]
    page = attack_page(f"ws://127.0.0.1:{_port(app)}/", attack_messages(app)).encode()

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(page)))
            self.end_headers()
            self.wfile.write(page)

        def log_message(self, *_: Any) -> None:
            pass

    srv = http.server.ThreadingHTTPServer((EVIL_IP, 0), Handler)
    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    try:
        yield f"http://evil.example:{srv.server_address[1]}/"
    finally:
        srv.shutdown()
        srv.server_close()


@pytest.fixture(scope="module")
def operator_context() -> Iterator[Any]:
    """A chromium where evil.example is 127.0.0.2 and rebind.example is 127.0.0.1
    (what an attacker's DNS would answer); one context, like the operator's browser."""
    why = ensure_chromium()
    if why is not None:
        pytest.skip(why)
    from playwright.sync_api import sync_playwright

    rules = f"--host-resolver-rules=MAP evil.example {EVIL_IP}, MAP rebind.example 127.0.0.1"
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=[*CHROMIUM_ARGS, rules])
        try:
            ctx = b.new_context(viewport={"width": 1280, "height": 800})
            yield ctx
            ctx.close()
        finally:
            b.close()


@pytest.mark.browser
def test_the_printed_url_opens_the_console_in_chromium(
    operator_context: Any, live_system: LiveSystem
) -> None:
    app = live_system.apps["c1"]
    page = operator_context.new_page()
    page.goto(app.url)
    page.get_by_role("button", name="Request control").wait_for(timeout=60_000)
    assert app.gate.url_path() in page.url
    assert operator_context.cookies() == []  # the key lives in the page's URL only
    page.close()


@pytest.mark.browser
def test_another_local_listener_never_learns_the_key(
    operator_context: Any, live_system: LiveSystem
) -> None:
    """After the console is open, the browser visits a listener on another loopback port
    (sent there by a hostile page): no header it receives carries the key. Cookies
    would have: they are per host, not per port."""
    app = live_system.apps["c1"]
    seen: list[str] = []

    class Listener(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            seen.append(self.requestline + "\n" + str(self.headers))
            body = b"<html><body><a id=next href='/again'>next</a></body></html>"
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *_: Any) -> None:
            pass

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Listener)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        page = operator_context.new_page()
        page.goto(app.url)
        page.get_by_role("button", name="Request control").wait_for(timeout=60_000)
        page.evaluate("u => { location.href = u; }", f"http://127.0.0.1:{srv.server_address[1]}/")
        page.wait_for_url("**/", timeout=30_000)
        page.click("#next")  # a same-site navigation on the listener: cookies would go too
        page.wait_for_url("**/again", timeout=30_000)
        page.close()
    finally:
        srv.shutdown()
        srv.server_close()
    assert len(seen) >= 2
    assert not any(app.gate.secret in r for r in seen), seen


def _outcome(page: Any) -> dict[str, Any]:
    # Closed (refused) or a message in (let in): whichever comes first.
    page.wait_for_function(
        "() => window.result && (window.result.closed || window.result.messages > 0)",
        timeout=30_000,
    )
    return dict(page.evaluate("() => window.result"))


@pytest.mark.browser
def test_a_page_from_another_origin_cannot_drive_the_console(
    operator_context: Any, live_system: LiveSystem, evil_site: str
) -> None:
    app = live_system.apps["c1"]
    before = app.gate.refused
    page = operator_context.new_page()
    page.goto(evil_site)
    r = _outcome(page)
    assert r["errored"] and not r["opened"] and r["messages"] == 0, r
    assert app.gate.refused > before  # refused by the gate, not lost on the way
    assert no_request_within(live_system, "c1", 2.0)
    page.close()


@pytest.mark.browser
def test_a_rebound_host_name_gets_nothing(operator_context: Any, live_system: LiveSystem) -> None:
    app = live_system.apps["c1"]
    port = _port(app)
    before = app.gate.refused
    page = operator_context.new_page()
    resp = page.goto(f"http://rebind.example:{port}/")
    assert resp is not None and resp.status == 403
    assert "Request control" not in page.content()
    # The rebound page's own-origin socket (what a rebinding attack then opens).
    page.evaluate(
        """([target, proto]) => {
            const r = window.result = {opened: false, messages: 0, errored: false, closed: false};
            const ws = new WebSocket(target, [proto]);
            ws.onopen = () => { r.opened = true; };
            ws.onmessage = () => { r.messages += 1; };
            ws.onerror = () => { r.errored = true; };
            ws.onclose = () => { r.closed = true; };
        }""",
        [f"ws://rebind.example:{port}/", SUBPROTOCOL],
    )
    r = _outcome(page)
    assert r["errored"] and not r["opened"] and r["messages"] == 0, r
    assert app.gate.refused >= before + 2
    assert no_request_within(live_system, "c1", 1.0)
    page.close()


# -- the control -----------------------------------------------------------------------------
def test_the_same_press_with_the_key_reaches_the_server(live_system: LiveSystem) -> None:
    """The attacks' messages are real presses: with the key they request control."""
    app = live_system.apps["c1"]
    port = _port(app)
    assert requests_logged(live_system, "c1") == 0
    with connect(
        f"ws://127.0.0.1:{port}{_key_path(app)}",
        origin=websockets.Origin(f"http://127.0.0.1:{port}"),
        subprotocols=[websockets.Subprotocol(SUBPROTOCOL)],
        open_timeout=10,
        max_size=None,
    ) as ws:
        cam, press = attack_messages(app)
        ws.send(cam)
        time.sleep(0.5)
        ws.send(press)
        end = time.monotonic() + 10
        while time.monotonic() < end and requests_logged(live_system, "c1") == 0:
            time.sleep(0.25)
    assert requests_logged(live_system, "c1") >= 1
