"""The Foxglove stream checks ``Origin`` (issue 22, found 4; docs/security.md, "Foxglove
stream"): a real ``mmteleop server --foxglove PORT`` on loopback, raw WebSocket clients
that forge the header, and the SDK's own port behind the front.

Browsers always send ``Origin`` on a WebSocket handshake and a page cannot set it, so a
client that sends ``Origin: X`` stands for a page of X.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import ssl
from collections.abc import Iterator
from pathlib import Path

import pytest
import websockets
from websockets.exceptions import InvalidStatus
from websockets.typing import Subprotocol

from mmteleop.errors import ConfigError
from mmteleop.server.live.foxglove_front import OriginPolicy
from mmteleop.server.live.process import ServerProcess, free_port
from mmteleop.server.live.settings import FOXGLOVE_ORIGINS
from tests.server.live.conftest import SCENARIO

SUBPROTOCOL = Subprotocol("foxglove.sdk.v1")


async def _handshake(port: int, origin: str | None) -> dict[str, object]:
    """serverInfo after a handshake with ``origin`` (None: no Origin header)."""
    headers = {} if origin is None else {"Origin": origin}
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                                  additional_headers=headers, open_timeout=10) as ws:  # fmt: skip
        info: dict[str, object] = json.loads(await asyncio.wait_for(ws.recv(), 10))
        return info


def handshake(port: int, origin: str | None) -> dict[str, object]:
    return asyncio.run(_handshake(port, origin))


def refused(port: int, origin: str | None) -> tuple[int, str]:
    """The HTTP status and body of a refused handshake (fails if it was accepted)."""
    with pytest.raises(InvalidStatus) as err:
        handshake(port, origin)
    resp = err.value.response
    return resp.status_code, resp.body.decode() if resp.body else ""


class Streaming:
    def __init__(self, tmp: Path, env: dict[str, str] | None = None) -> None:
        self.fox = free_port()
        self.srv = ServerProcess(SCENARIO, tmp / "s.sqlite", "--foxglove", str(self.fox),
                                 env=env)  # fmt: skip


@pytest.fixture(scope="module")
def default(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Streaming]:
    s = Streaming(tmp_path_factory.mktemp("fox-default"))
    yield s
    s.srv.stop()


@pytest.mark.parametrize(
    "origin",
    ["http://evil.example", "https://evil.example:443", "null", "http://127.0.0.1.evil.example",
     "https://app.foxglove.dev.evil.example", "http://localhost.evil.example:8080",
     "https://127.0.0.1:8443", "http://127.0.0.2:8000"],
)  # fmt: skip
def test_a_foreign_origin_is_refused_at_the_handshake(default: Streaming, origin: str) -> None:
    status, body = refused(default.fox, origin)
    assert status == 403
    assert repr(origin) in body and "foxglove_origins" in body


@pytest.mark.parametrize(
    "origin",
    ["http://127.0.0.1:5173", "http://localhost:8080", "http://[::1]:3000", "http://127.0.0.1",
     "https://app.foxglove.dev", None],
)  # fmt: skip
def test_loopback_pages_foxglove_and_native_clients_get_the_stream(
    default: Streaming, origin: str | None
) -> None:
    info = handshake(default.fox, origin)
    assert info["op"] == "serverInfo" and info["capabilities"] == []


def _listening_ports(pid: int) -> set[int]:
    """TCP ports that process ``pid`` listens on (from /proc)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            for line in list(f)[1:]:
                cols = line.split()
                if cols[3] == "0A" and cols[9] in inodes:  # LISTEN
                    ports.add(int(cols[1].rsplit(":", 1)[1], 16))
    return ports


def test_the_sdk_port_behind_the_front_is_closed_to_pages(default: Streaming) -> None:
    """A page that finds the SDK server's own port can neither speak plain ws:// to it
    nor complete a wss:// handshake (its certificate is trusted by the front alone)."""
    inner = _listening_ports(default.srv.proc.pid) - {default.srv.port, default.fox}
    assert len(inner) == 1, inner
    port = inner.pop()

    async def plain() -> None:
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                                      open_timeout=5) as ws:  # fmt: skip
            await ws.recv()

    async def tls() -> None:
        ctx = ssl.create_default_context()  # what a browser trusts: not this certificate
        async with websockets.connect(f"wss://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                                      ssl=ctx, open_timeout=5) as ws:  # fmt: skip
            await ws.recv()

    with pytest.raises((OSError, websockets.exceptions.WebSocketException, TimeoutError)):
        asyncio.run(plain())
    with pytest.raises(ssl.SSLCertVerificationError):
        asyncio.run(tls())
    # The front still serves (through the same inner port).
    assert handshake(default.fox, "http://127.0.0.1:8080")["op"] == "serverInfo"


def test_the_allow_list_and_native_clients_are_configurable(tmp_path: Path) -> None:
    """``MMTELEOP_FOXGLOVE_ORIGINS`` replaces the list; ``..._ALLOW_NO_ORIGIN=false``
    refuses a client without Origin."""
    env = {"MMTELEOP_FOXGLOVE_ORIGINS": json.dumps(["https://viz.example.org"]),
           "MMTELEOP_FOXGLOVE_ALLOW_NO_ORIGIN": "false"}  # fmt: skip
    s = Streaming(tmp_path, env)
    try:
        assert handshake(s.fox, "https://viz.example.org")["op"] == "serverInfo"
        assert refused(s.fox, "http://127.0.0.1:5173")[0] == 403
        status, body = refused(s.fox, None)
        assert status == 403 and "without Origin" in body
    finally:
        s.srv.stop()


def test_a_bad_allow_list_entry_is_named() -> None:
    for entry in ("app.foxglove.dev", "https://x.example/path", "ftp://x.example", "https://"):
        with pytest.raises(ConfigError, match=re.escape(repr(entry))):
            OriginPolicy.of([entry])


def test_the_default_policy_in_one_place() -> None:
    p = OriginPolicy.of(FOXGLOVE_ORIGINS)
    assert p.allows("http://localhost:1") and p.allows("https://app.foxglove.dev")
    assert not p.allows("http://localhost:1x") and not p.allows("https://app.foxglove.dev:444")
    assert p.allows(None) and not OriginPolicy.of(FOXGLOVE_ORIGINS, False).allows(None)


PAGE = """<!doctype html><meta charset="utf-8"><title>page</title><script>
const r = window.result = {opened: false, messages: 0, errored: false, closed: false, op: null};
const ws = new WebSocket("ws://127.0.0.1:%d/", ["foxglove.sdk.v1"]);
ws.onopen = () => { r.opened = true; };
ws.onmessage = (e) => {
  r.messages += 1;
  if (r.op === null && typeof e.data === "string") r.op = JSON.parse(e.data).op;
};
ws.onerror = () => { r.errored = true; };
ws.onclose = () => { r.closed = true; };
</script>"""


@pytest.fixture
def pages(default: Streaming) -> Iterator[dict[str, str]]:
    """The same page, which opens the stream, served from a foreign origin
    (``http://evil.example:P``, mapped to 127.0.0.2) and from a loopback one."""
    import http.server
    import threading

    body = (PAGE % default.fox).encode()

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *_: object) -> None:
            pass

    servers = [http.server.ThreadingHTTPServer((ip, 0), Handler)
               for ip in ("127.0.0.2", "127.0.0.1")]  # fmt: skip
    for s in servers:
        threading.Thread(target=s.serve_forever, daemon=True).start()
    try:
        yield {"foreign": f"http://evil.example:{servers[0].server_address[1]}/",
               "loopback": f"http://127.0.0.1:{servers[1].server_address[1]}/"}  # fmt: skip
    finally:
        for s in servers:
            s.shutdown()
            s.server_close()


@pytest.mark.browser
def test_in_chromium_a_foreign_page_gets_nothing_and_a_loopback_page_the_stream(
    pages: dict[str, str],
) -> None:
    from tests.e2e.conftest import CHROMIUM, CHROMIUM_ARGS, ensure_chromium

    why = ensure_chromium()
    if why is not None:
        pytest.skip(why)
    from playwright.sync_api import sync_playwright

    rules = "--host-resolver-rules=MAP evil.example 127.0.0.2"
    results = {}
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=[*CHROMIUM_ARGS, rules])
        try:
            for name, url in pages.items():
                page = b.new_page()
                page.goto(url)
                page.wait_for_function(
                    "() => window.result.closed || window.result.messages > 0", timeout=30_000
                )
                results[name] = page.evaluate("() => window.result")
                page.close()
        finally:
            b.close()
    foreign, loopback = results["foreign"], results["loopback"]
    assert foreign["errored"] and not foreign["opened"] and foreign["messages"] == 0, foreign
    assert loopback["opened"] and loopback["op"] == "serverInfo", loopback


def _raw(port: int, request: bytes) -> bytes:
    """What the front answers to ``request`` (read until it closes)."""
    import socket

    with socket.create_connection(("127.0.0.1", port), timeout=15) as s:
        s.sendall(request)
        got = b""
        while chunk := s.recv(65536):
            got += chunk
        return got


def _upgrade(*headers: str) -> bytes:
    lines = ["GET / HTTP/1.1", "Host: 127.0.0.1", "Upgrade: websocket", "Connection: Upgrade",
             "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==", "Sec-WebSocket-Version: 13",
             "Sec-WebSocket-Protocol: foxglove.sdk.v1", *headers]  # fmt: skip
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def test_smuggled_oversized_and_malformed_handshakes_are_refused(default: Streaming) -> None:
    """Two Origin headers (an allowed one to hide a foreign one), a head past 16 KiB and
    a request that is not HTTP get an HTTP error and nothing of the stream."""
    two = _raw(default.fox, _upgrade("Origin: http://127.0.0.1:8080", "Origin: http://evil.example"))
    assert two.startswith(b"HTTP/1.1 400") and b"more than one Origin" in two
    big = _raw(default.fox, _upgrade("Origin: http://127.0.0.1:8080", "X-Pad: " + "a" * 20_000))
    assert big.startswith(b"HTTP/1.1 431")
    junk = _raw(default.fox, b"\x16\x03\x01 not http at all\r\n\r\n")
    assert junk.startswith(b"HTTP/1.1 400")
    for answer in (two, big, junk):
        assert b"serverInfo" not in answer and b"101 Switching" not in answer
    ok = _raw_first(default.fox, _upgrade("Origin: http://127.0.0.1:8080"))
    assert ok.startswith(b"HTTP/1.1 101")  # the control: the same request, one Origin


def _raw_first(port: int, request: bytes) -> bytes:
    import socket

    with socket.create_connection(("127.0.0.1", port), timeout=15) as s:
        s.sendall(request)
        return s.recv(65536)
