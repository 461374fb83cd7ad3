"""The console page's gate (console/app/page_gate.py, docs/security.md "Console pages").

First the gate's decisions on their own, then a real gated viser server (a scene
node and a button, as a console has) against raw WebSocket clients that forge
``Origin`` and ``Host`` or omit the session key: each is refused at the handshake
and receives no byte of the scene; the right Host + Origin + key path gets it.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
import viser
import websockets
import zstandard
from websockets.exceptions import InvalidStatus

from mmteleop.console.app.page_gate import (
    PageGate,
    allowed_netlocs,
    env_allowed,
    gated_viser_server,
    parse_allowed,
)
from mmteleop.errors import ConfigError

PORT = 8081
SECRET = "s" * 43
GOOD = {"Host": f"127.0.0.1:{PORT}", "Origin": f"http://127.0.0.1:{PORT}"}


def _ws(gate: PageGate, **headers: str) -> dict[str, str]:
    return {"Upgrade": "websocket", "Connection": "Upgrade", **headers}


def _key(gate: PageGate, value: str | None = None) -> str:
    """The page's path with the session key (or ``value`` in its place)."""
    return f"/k/{gate.secret if value is None else value}/"


@pytest.fixture
def gate() -> PageGate:
    return PageGate("127.0.0.1", secret=SECRET)


# -- decisions ---------------------------------------------------------------------------
def test_the_right_host_origin_and_key_pass(gate: PageGate) -> None:
    assert gate.check(_key(gate), _ws(gate, **GOOD), PORT) is None
    assert gate.check(_key(gate).rstrip("/"), _ws(gate, **GOOD), PORT) is None  # viser's URL
    for host in (f"localhost:{PORT}", f"[::1]:{PORT}"):
        h = _ws(gate, Host=host, Origin=f"http://{host}")
        assert gate.check(_key(gate), h, PORT) is None, host
    # No Origin: not a browser (browsers always send one on a WebSocket); key needed.
    assert gate.check(_key(gate), _ws(gate, Host=GOOD["Host"]), PORT) is None


@pytest.mark.parametrize(
    "headers, status",
    [
        ({**GOOD, "Origin": "http://evil.example"}, 403),  # cross-site WebSocket hijacking
        ({**GOOD, "Origin": "null"}, 403),  # sandboxed frame, file:// page
        ({**GOOD, "Origin": f"http://127.0.0.1:{PORT + 1}"}, 403),  # another local page
        ({**GOOD, "Origin": f"https://127.0.0.1:{PORT}"}, 403),  # not what is served
        ({"Host": f"evil.example:{PORT}", "Origin": f"http://evil.example:{PORT}"}, 403),
        ({**GOOD, "Host": f"127.0.0.1:{PORT + 1}"}, 403),  # the port is part of the Host
        ({"Origin": GOOD["Origin"]}, 403),  # no Host at all
    ],
)
def test_a_foreign_origin_or_host_is_refused_even_with_the_key(
    gate: PageGate, headers: dict[str, str], status: int
) -> None:
    a = gate.check(_key(gate), _ws(gate, **headers), PORT)
    assert a is not None and a.status == status


def test_repeated_host_or_origin_headers_are_refused(gate: PageGate) -> None:
    two_hosts = [*_ws(gate, **GOOD).items(), ("Host", "evil.example")]
    assert (a := gate.check(_key(gate), two_hosts, PORT)) is not None and a.status == 403
    two_origins = [*_ws(gate, **GOOD).items(), ("Origin", "http://e.x")]
    assert (a := gate.check(_key(gate), two_origins, PORT)) is not None and a.status == 403


@pytest.mark.parametrize(
    "path",
    [
        "/",  # no key
        "/k/" + "t" * 43 + "/",  # a wrong key
        "/k/" + SECRET[:-1] + "/",  # a prefix of it
        "/k/" + SECRET + "x/",  # longer
        "/?key=" + SECRET,  # the key elsewhere than the path
        "/x/k/" + SECRET + "/",
        "/K/" + SECRET + "/",
    ],
)
def test_a_socket_or_page_without_the_key_is_refused(gate: PageGate, path: str) -> None:
    for headers in (_ws(gate, **GOOD), GOOD):
        a = gate.check(path, headers, PORT)
        assert a is not None and a.status == 401, (path, headers)


def test_a_page_without_the_key_says_what_to_open(gate: PageGate) -> None:
    """A clear refusal naming the printed URL, rather than a page that never connects."""
    a = gate.check("/", GOOD, PORT)
    assert a is not None and a.status == 401 and b"printed" in a.body
    assert dict(a.headers)["Cache-Control"] == "no-store"
    # Not even viser's own files without the key, and never to a foreign Host.
    assert (a := gate.check("/favicon.ico", GOOD, PORT)) is not None and a.status == 401
    a = gate.check(_key(gate) + "favicon.ico", {"Host": f"evil.example:{PORT}"}, PORT)
    assert a is not None and a.status == 403


def test_viser_sees_the_path_without_the_key(gate: PageGate) -> None:
    assert gate.viser_path(_key(gate)) == "/"
    assert gate.viser_path(_key(gate).rstrip("/")) == "/"
    assert gate.viser_path(_key(gate) + "a/b.js?x=1") == "/a/b.js?x=1"
    assert gate.url_path() == _key(gate)


def test_allowed_hosts_follow_the_bind_address() -> None:
    loop = allowed_netlocs("127.0.0.1", 9000)
    assert loop == {"127.0.0.1:9000", "localhost:9000", "[::1]:9000"}
    assert "127.0.0.5:9000" in allowed_netlocs("127.0.0.5", 9000)
    assert allowed_netlocs("192.168.1.5", 9000) == {"192.168.1.5:9000"}
    assert "[fd00::5]:9000" in allowed_netlocs("fd00::5", 9000)
    assert {"0.0.0.0:9000", "127.0.0.1:9000"} <= allowed_netlocs("0.0.0.0", 9000)
    assert {"127.0.0.1:80", "127.0.0.1"} <= allowed_netlocs("127.0.0.1", 80)  # default port


def test_configured_proxy_origins_and_hosts() -> None:
    hosts, origins = parse_allowed(["https://Console.Example.org", "10.0.0.5:8081"])
    assert hosts == {"console.example.org", "10.0.0.5:8081"}
    assert origins == {
        "https://console.example.org",
        "http://10.0.0.5:8081",
        "https://10.0.0.5:8081",
    }
    g = PageGate("127.0.0.1", ("https://console.example.org",), secret=SECRET)
    h = _ws(g, Host="console.example.org", Origin="https://console.example.org")
    assert g.check(_key(g), h, PORT) is None
    assert env_allowed({"MMTELEOP_CONSOLE_ORIGINS": " a:1, ,https://b "}) == ("a:1", "https://b")


@pytest.mark.parametrize(
    "entry", ["https://x.org/path", "ftp://x.org", "x.org:99999", "https://u@x.org", "a b", "//"]
)
def test_a_bad_configured_origin_is_named(entry: str) -> None:
    with pytest.raises(ConfigError, match="allowed console origin"):
        PageGate("127.0.0.1", (entry,))


def test_a_short_secret_is_refused() -> None:
    with pytest.raises(ConfigError, match="at least 16"):
        PageGate("127.0.0.1", secret="short")


def test_fresh_gates_have_distinct_long_secrets() -> None:
    a, b = PageGate("127.0.0.1"), PageGate("127.0.0.1")
    assert a.secret != b.secret and len(a.secret) >= 40


# -- a real gated viser server -------------------------------------------------------------
@pytest.fixture(scope="module")
def served() -> Iterator[tuple[PageGate, Any, int]]:
    gate = PageGate("127.0.0.1")
    srv = gated_viser_server(gate, host="127.0.0.1", port=0, verbose=False)
    srv.scene.add_box("/scene_marker_box", color=(1.0, 0.0, 0.0), dimensions=(1.0, 1.0, 1.0))
    pressed: list[int] = []
    button = srv.gui.add_button("Press-me-marker")
    button.on_click(lambda _: pressed.append(1))
    try:
        yield gate, srv, srv.get_port()
    finally:
        srv.stop()


def viser_payload(frame: bytes) -> bytes:
    """The msgpack of one viser frame (16-byte header of sizes, zstd, raw buffers)."""
    n, c = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    return zstandard.ZstdDecompressor().decompress(frame[16 : 16 + c], max_output_size=n)


async def first_bytes(port: int, headers: dict[str, str], origin: str | None,
                      path: str = "/") -> bytes:  # fmt: skip
    """Connect like viser's client and read for a second (the frames' msgpack, joined);
    raises InvalidStatus if refused."""
    got = b""
    async with websockets.connect(
        f"ws://127.0.0.1:{port}{path}",
        subprotocols=[websockets.Subprotocol(f"viser-v{viser.__version__}")],
        additional_headers=headers,
        origin=websockets.Origin(origin) if origin else None,
        open_timeout=5,
    ) as ws:
        with pytest.raises(TimeoutError):
            async with asyncio.timeout(1.0):
                while True:
                    m = await ws.recv()
                    got += viser_payload(m) if isinstance(m, bytes) else m.encode()
    return got


@pytest.mark.parametrize(
    "case",
    ["forged Origin", "forged Host (DNS rebinding)", "no key", "wrong key", "null Origin"],
)
async def test_forged_sockets_get_nothing(served: tuple[PageGate, Any, int], case: str) -> None:
    gate, _, port = served
    own = f"http://127.0.0.1:{port}"
    key = _key(gate).rstrip("/")
    headers, origin, path, status = {
        "forged Origin": ({}, "http://evil.example", key, 403),
        "forged Host (DNS rebinding)": (
            {"Host": f"evil.example:{port}"},
            f"http://evil.example:{port}",
            key,
            403,
        ),
        "no key": ({}, own, "/", 401),
        "wrong key": ({}, own, _key(gate, "w" * 43), 401),
        "null Origin": ({}, "null", key, 403),
    }[case]
    with pytest.raises(InvalidStatus) as err:
        await first_bytes(port, headers, origin, path)
    resp = err.value.response
    assert resp.status_code == status
    # The refusal is the gate's short text: no scene node, no GUI id in it.
    assert b"scene_marker_box" not in resp.body and b"Press-me-marker" not in resp.body
    assert len(resp.body) < 300


async def test_the_operators_socket_gets_the_scene(served: tuple[PageGate, Any, int]) -> None:
    gate, _, port = served
    own = f"http://127.0.0.1:{port}"
    got = await first_bytes(port, {}, own, _key(gate).rstrip("/"))
    assert b"scene_marker_box" in got and b"Press-me-marker" in got


def test_the_printed_url_loads_the_page(served: tuple[PageGate, Any, int]) -> None:
    gate, _, port = served
    with httpx.Client(timeout=10) as http:
        assert http.get(f"http://127.0.0.1:{port}/").status_code == 401
        r = http.get(f"http://127.0.0.1:{port}{gate.url_path()}?fixedDpr=0.5")
        assert r.status_code == 200 and b"<html" in r.content
        assert r.headers["X-Frame-Options"] == "DENY"  # no other site may frame it
        assert r.headers["Content-Security-Policy"] == "frame-ancestors 'none'"
        assert r.headers["Referrer-Policy"] == "no-referrer"  # the key stays in its URL
        assert "set-cookie" not in r.headers


def test_a_viser_that_bypasses_the_seam_is_not_served(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail closed: if viser stops building its server through websockets' ``serve``."""
    stopped: list[int] = []

    class Ungated:  # a ViserServer that serves without calling websockets' serve
        def __init__(self, **_: Any) -> None:
            pass

        def stop(self) -> None:
            stopped.append(1)

    monkeypatch.setattr(viser, "ViserServer", Ungated)
    with pytest.raises(ConfigError, match="cannot be gated"):
        gated_viser_server(PageGate("127.0.0.1"), host="127.0.0.1", port=0)
    assert stopped == [1]


# -- configuration through the console and its command ---------------------------------------
def test_the_console_takes_origins_from_its_option_and_the_environment(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from mmteleop.console.app.viser_app import ConsoleApp

    monkeypatch.setenv("MMTELEOP_CONSOLE_ORIGINS", "https://proxy.example.org")
    app = ConsoleApp("http://127.0.0.1:9", "c1", "t", port=0, allowed_origins=("10.0.0.5:81",))
    assert {"proxy.example.org", "10.0.0.5:81", "127.0.0.1:8081"} <= app.gate.hosts(8081)
    assert f"/k/{app.gate.secret}/" in app.url and app.gate.secret not in app.public_url


def test_a_bad_console_origin_option_is_named_by_the_command() -> None:
    from typer.testing import CliRunner

    from mmteleop.cli.main import app as cli_app

    res = CliRunner().invoke(
        cli_app,
        ["console", "--operator", "c1", "--token", "t", "--console-origin", "https://x.org/p"],
    )
    assert res.exit_code == 2
    assert "https://x.org/p" in res.output and "not an origin" in res.output


def test_viser_banner_without_the_key_is_not_printed(capsys: pytest.CaptureFixture[str]) -> None:
    """viser prints its bare address, which only leads to a 401; the console prints its URL."""
    srv = gated_viser_server(PageGate("127.0.0.1"), host="127.0.0.1", port=0, verbose=False)
    try:
        out = capsys.readouterr().out
        assert f"127.0.0.1:{srv.get_port()}" not in out, out
    finally:
        srv.stop()
