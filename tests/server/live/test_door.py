"""The door against stuck and greedy clients: a real ``mmteleop server`` on 127.0.0.1 (issue 25).

Slow headers and short bodies are closed by their deadlines (a short configured
one here, the defaults once), an answer given before the body is read closes the
connection instead of reading the rest, and neither an anonymous flood nor one
token's many connections takes ``/health`` or another token's calls away.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest

from mmteleop.scenarios.schema.config import resolve_scenario
from mmteleop.server.live.process import ServerProcess

pytestmark = pytest.mark.slow

HEADER_S, BODY_S = 2.0, 3.0
"""The deadlines of the module's server [s] (short, so the test is)."""


def _server(tmp: Path, **env: str) -> ServerProcess:
    return ServerProcess(resolve_scenario("paper/group4"), tmp / "d.sqlite",
                         env={"MMTELEOP_OBSERVERS": '["o1"]', **env})  # fmt: skip


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    s = _server(tmp_path_factory.mktemp("door"), MMTELEOP_HEADER_TIMEOUT_S=str(HEADER_S),
                MMTELEOP_BODY_TIMEOUT_S=str(BODY_S))  # fmt: skip
    try:
        yield s
    finally:
        s.stop()


def _connect(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    s.setblocking(False)
    return s


def _closed(s: socket.socket) -> bool:
    """Whether the server has closed ``s`` (EOF or reset; an answer before it is read)."""
    try:
        while True:
            data = s.recv(65536)
            if not data:
                return True
    except BlockingIOError:
        return False
    except OSError:
        return True


def _hold(socks: list[socket.socket], feed: Callable[[int, socket.socket], object],
          period_s: float, limit_s: float) -> list[float | None]:  # fmt: skip
    """Feed every open socket every ``period_s`` until all are closed or ``limit_s`` passes;
    returns when each was seen closed [s from now] (None: still open at the end)."""
    t0 = time.monotonic()
    closed: list[float | None] = [None] * len(socks)
    k = 0
    while time.monotonic() - t0 < limit_s and None in closed:
        for i, s in enumerate(socks):
            if closed[i] is None:
                try:
                    feed(k, s)
                except OSError:
                    closed[i] = time.monotonic() - t0
                    continue
                if _closed(s):
                    closed[i] = time.monotonic() - t0
        k += 1
        time.sleep(period_s)
    return closed


def _health_polls(url: str, stop: threading.Event, out: list[float | None]) -> None:
    """GET /health twice a second until ``stop``; each answer's time [s] (None: failed)."""
    with httpx.Client(base_url=url, timeout=5) as http:
        while not stop.is_set():
            t = time.monotonic()
            try:
                ok = http.get("/health").status_code == 200
            except httpx.HTTPError:
                ok = False
            out.append(time.monotonic() - t if ok else None)
            stop.wait(0.5)


def _slowloris(port: int, n: int, period_s: float, limit_s: float,
               health_url: str) -> tuple[list[float | None], list[float | None]]:  # fmt: skip
    request = b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Pad: " + b"a" * 10_000
    socks = [_connect(port) for _ in range(n)]
    stop, polls = threading.Event(), []  # type: ignore[var-annotated]
    poller = threading.Thread(target=_health_polls, args=(health_url, stop, polls))
    poller.start()
    try:
        closed = _hold(socks, lambda k, s: s.send(request[k : k + 1]), period_s, limit_s)
    finally:
        stop.set()
        poller.join()
        for s in socks:
            s.close()
    return closed, polls


def test_slow_headers_are_closed_by_their_deadline(srv: ServerProcess) -> None:
    """30 connections sending their headers a byte every 0.5 s: all closed by the deadline."""
    closed, polls = _slowloris(srv.port, 30, 0.5, HEADER_S + 8.0, srv.url)
    assert None not in closed, closed
    assert max(c for c in closed if c is not None) <= HEADER_S + 2.0, closed
    assert polls and None not in polls, polls  # /health answered all along


def test_a_short_body_is_closed_by_its_deadline(srv: ServerProcess) -> None:
    """Valid token, Content-Length 10 000, 10 bytes sent: 408 and closed within the deadline."""
    head = (f"POST /consoles/c1/request HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            f"Authorization: Bearer {srv.tokens['c1']}\r\nContent-Type: application/json\r\n"
            f"Content-Length: 10000\r\n\r\n{{\"object_i").encode()  # fmt: skip
    socks = [_connect(srv.port) for _ in range(10)]
    answers = b""
    try:
        for s in socks:
            s.send(head)
        t0 = time.monotonic()
        closed = [None] * len(socks)  # type: list[float | None]
        while time.monotonic() - t0 < BODY_S + 8.0 and None in closed:
            for i, s in enumerate(socks):
                if closed[i] is None:
                    try:
                        data = s.recv(65536)
                    except BlockingIOError:
                        continue
                    except OSError:
                        data = b""
                    answers += data
                    if not data:
                        closed[i] = time.monotonic() - t0
            time.sleep(0.05)
    finally:
        for s in socks:
            s.close()
    assert None not in closed, closed
    assert max(c for c in closed if c is not None) <= BODY_S + 2.0, closed
    # Each is answered: 408 at the deadline, or at once 429 past the token's bound of
    # requests being served (8 by default), and closed.
    n408, n429 = answers.count(b" 408 Request Timeout"), answers.count(b"too_many_inflight")
    assert n408 + n429 == len(socks) and n408 >= 1, answers[:500]
    assert httpx.get(srv.url + "/health", timeout=5).status_code == 200


def test_a_refused_upload_is_closed_not_drained(srv: ServerProcess) -> None:
    """Token-less chunked 50 MB upload: 401, then the connection closes, the rest unsent."""
    s = socket.create_connection(("127.0.0.1", srv.port), timeout=10)
    answer = bytearray()

    def read() -> None:
        try:
            while data := s.recv(65536):
                answer.extend(data)
        except OSError:
            pass

    reader = threading.Thread(target=read)
    reader.start()
    s.sendall(b"POST /consoles/c1/request HTTP/1.1\r\nHost: 127.0.0.1\r\n"
              b"Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n")  # fmt: skip
    chunk = b"%x\r\n%s\r\n" % (1 << 16, b"x" * (1 << 16))
    sent = 0
    try:
        while sent < 50 << 20:
            s.sendall(chunk)
            sent += 1 << 16
    except OSError:  # reset or broken pipe: the server closed (what it should do)
        pass
    finally:
        reader.join(10)
        s.close()
    assert bytes(answer).startswith(b"HTTP/1.1 401"), bytes(answer[:200])
    assert b"connection: close" in bytes(answer).lower(), bytes(answer[:400])
    # Had the server read on, all 50 MB would go through; loopback buffers hold a few MB.
    assert sent < 20 << 20, f"{sent / 2**20:.1f} MB sent before the server closed"


def test_an_anonymous_flood_leaves_health_and_tokens_alone(srv: ServerProcess) -> None:
    """Four loops requesting / as fast as they can from 127.0.0.1 (over the anonymous
    limit): authenticated and token-less /health polls and a token's reads still answer."""
    stop = threading.Event()
    flood_codes: list[int] = []

    def flood() -> None:
        with httpx.Client(base_url=srv.url, timeout=5) as http:
            while not stop.is_set():
                flood_codes.append(http.get("/").status_code)

    floods = [threading.Thread(target=flood) for _ in range(4)]
    for th in floods:
        th.start()
    try:
        time.sleep(1.5)  # the anonymous bucket's burst is used up
        codes = []
        with (httpx.Client(base_url=srv.url, headers=srv.headers("c2"), timeout=5) as tok,
              httpx.Client(base_url=srv.url, timeout=5) as anon):  # fmt: skip
            for _ in range(10):
                codes += [tok.get("/health").status_code, anon.get("/health").status_code,
                          tok.get("/session/time").status_code]  # fmt: skip
                time.sleep(0.2)
    finally:
        stop.set()
        for th in floods:
            th.join()
    assert 429 in flood_codes  # the flood itself is limited
    assert codes == [200] * 30, codes


def _ask(port: int, path: str, token: str | None) -> tuple[socket.socket, bytes]:
    """One keep-alive GET on a new connection, left open; the socket and the answer's head."""
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    auth = f"Authorization: Bearer {token}\r\n" if token else ""
    s.sendall(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n{auth}\r\n".encode())
    head = b""
    while b"\r\n\r\n" not in head:
        data = s.recv(65536)
        if not data:
            break
        head += data
    return s, head


def test_one_tokens_connections_are_bounded_not_the_others(tmp_path: Path) -> None:
    """12 open connections with c1's token and 6 token-less ones against bounds of 8 and 4:
    the excess gets 429 and is closed; c2 still connects and is answered."""
    s = _server(tmp_path, MMTELEOP_MAX_CONNECTIONS_PER_TOKEN="8",
                MMTELEOP_MAX_ANON_CONNECTIONS="4")  # fmt: skip
    held: list[socket.socket] = []
    try:
        t0 = time.monotonic()
        mine, anon = [], []
        for _ in range(12):
            c, head = _ask(s.port, "/session/time", s.tokens["c1"])
            held.append(c)
            mine.append(head[9:12])
        for _ in range(6):
            c, head = _ask(s.port, "/health", None)
            held.append(c)
            anon.append(head[9:12])
        c, head = _ask(s.port, "/session/time", s.tokens["c2"])
        held.append(c)
        elapsed = time.monotonic() - t0
    finally:
        for c in held:
            c.close()
        s.stop()
    assert elapsed < 4.0  # within uvicorn's keep-alive of 5 s: all were open together
    assert mine == [b"200"] * 8 + [b"429"] * 4, mine
    assert anon == [b"200"] * 4 + [b"429"] * 2, anon
    assert head.startswith(b"HTTP/1.1 200"), head


def test_the_default_deadlines_close_stuck_clients_within_40_s(tmp_path: Path) -> None:
    """Default settings: headers a byte a second and a short body, both closed within 40 s."""
    s = _server(tmp_path)
    try:
        head = (f"POST /consoles/c1/request HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                f"Authorization: Bearer {s.tokens['c1']}\r\n"
                f"Content-Length: 5000\r\n\r\n{{").encode()  # fmt: skip
        short = [_connect(s.port) for _ in range(5)]
        for c in short:
            c.send(head)
        t0 = time.monotonic()
        closed, polls = _slowloris(s.port, 10, 1.0, 45.0, s.url)
        t_short: list[float | None] = [None] * len(short)
        while None in t_short and time.monotonic() - t0 < 45.0:
            for i, c in enumerate(short):
                if t_short[i] is None and _closed(c):
                    t_short[i] = time.monotonic() - t0
            time.sleep(0.1)
        for c in short:
            c.close()
    finally:
        s.stop()
    assert None not in closed and max(c for c in closed if c is not None) <= 40.0, closed
    assert None not in t_short and max(c for c in t_short if c is not None) <= 40.0, t_short
    assert polls and None not in polls, polls
