"""``mmteleop up`` owns its processes (issue 22, found 3; docs/security.md, "``up`` and
its processes"): real ``up`` and server processes on loopback.

* A foreign server holding the port makes ``up`` refuse, and gets no token.
* Only the child started with ``up``'s nonce can answer its challenge, and only with
  the token file it wrote (:mod:`mmteleop.ownership`).
* SIGTERM, SIGHUP and SIGINT to ``up`` (started like a script would: its own
  session, no terminal, stdin closed, SIGINT ignored as for a background job) stop
  its server child and free the port; so does SIGKILL, through the parent pipe.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import httpx
import pytest

from mmteleop.cli.launch import wait_own_server
from mmteleop.errors import MMTeleopError
from mmteleop.ownership import NONCE_ENV, new_challenge, new_nonce
from mmteleop.server.live.process import ServerProcess, free_port
from tests.server.live.conftest import SCENARIO

READY = "Ctrl-C stops everything."


class Foreign:
    """A tiny HTTP server that is not ours: 200 JSON to everything, remembers requests."""

    def __init__(self, port: int, body: dict[str, object]) -> None:
        seen: list[tuple[str, str, dict[str, str]]] = []
        self.seen = seen
        payload = json.dumps(body).encode()

        class Handler(BaseHTTPRequestHandler):
            def _answer(self) -> None:
                seen.append((self.command, self.path, dict(self.headers.items())))
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload)

            do_GET = do_POST = _answer

            def log_message(self, *_: object) -> None:
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", port), Handler)
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def foreign() -> Iterator[Foreign]:
    srv = Foreign(free_port(), {"status": "ok", "scenario": "live_mmss", "t": 1.0})
    yield srv
    srv.close()


def port_free(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


def children(pid: int) -> list[int]:
    """Pids whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry))
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def start_up(tmp_path: Path, port: int) -> tuple[subprocess.Popen[bytes], Path]:
    """``mmteleop up`` as a script would start it in the background: a new session (no
    controlling terminal), stdin closed, SIGINT ignored (``cmd &`` in a script)."""
    out = tmp_path / "up.out"
    cmd = [sys.executable, "-m", "mmteleop.cli", "up", str(SCENARIO), "--port", str(port),
           "--low-poly", "--log", str(tmp_path / "s.sqlite")]  # fmt: skip
    with out.open("wb") as f:
        proc = subprocess.Popen(
            ["sh", "-c", "trap '' INT; exec \"$@\"", "sh", *cmd],
            stdin=subprocess.DEVNULL,
            stdout=f,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    return proc, out


def wait_ready(proc: subprocess.Popen[bytes], out: Path, timeout_s: float = 120.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if READY in out.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            pytest.fail(f"up exited with {proc.returncode}: {out.read_text()}")
        time.sleep(0.5)
    pytest.fail(f"up not ready after {timeout_s:g} s: {out.read_text()}")


def reap(pids: list[int]) -> None:
    for pid in pids:
        if alive(pid):
            os.kill(pid, signal.SIGKILL)


def test_a_foreign_server_on_the_port_makes_up_refuse_and_gets_no_token(
    tmp_path: Path, foreign: Foreign
) -> None:
    port = foreign.httpd.server_address[1]
    (tmp_path / "s.sqlite").write_bytes(b"the log of the session on that port")
    proc, out = start_up(tmp_path, int(port))
    try:
        code = proc.wait(90)
    except subprocess.TimeoutExpired:
        reap([proc.pid, *children(proc.pid)])
        pytest.fail(f"up ran on a port another server holds: {out.read_text()}")
    text = out.read_text()
    assert code == 2, text
    assert f"port 127.0.0.1:{port} is taken" in " ".join(text.split()), text
    assert not (tmp_path / "s.sqlite.tokens.json").exists()  # no server was started
    assert (tmp_path / "s.sqlite").read_bytes() == b"the log of the session on that port"
    for method, path, headers in foreign.seen:
        assert "authorization" not in {k.lower() for k in headers}, (method, path)
        assert path.startswith("/health"), (method, path)


def test_only_the_child_with_the_nonce_proves_it_with_its_token_file(tmp_path: Path) -> None:
    nonce = new_nonce()
    srv = ServerProcess(SCENARIO, tmp_path / "s.sqlite", env={NONCE_ENV: nonce})
    try:
        assert wait_own_server(srv.url, nonce, srv.token_file, srv.proc, 10) == srv.tokens
        c = new_challenge()
        plain = httpx.get(srv.url + "/health").json()
        a = httpx.get(srv.url + "/health", params={"challenge": c}).json()["proof"]
        b = httpx.get(srv.url + "/health", params={"challenge": new_challenge()}).json()["proof"]
        assert "proof" not in plain and a != b and nonce not in (a, b)
        assert all(t not in json.dumps(a) for t in srv.tokens.values())
        bad = httpx.get(srv.url + "/health", params={"challenge": "x" * 40})
        assert bad.status_code == 422 and bad.json()["field"] == "query.challenge"
        with pytest.raises(MMTeleopError, match="does not match the token file"):
            wait_own_server(srv.url, new_nonce(), srv.token_file, srv.proc, 2)
        # A token file that is not the one this server wrote (another run's).
        stale = tmp_path / "stale.tokens.json"
        stale.write_text(json.dumps({k: {"token": v + "x"} for k, v in srv.tokens.items()}))
        with pytest.raises(MMTeleopError, match="does not match the token file"):
            wait_own_server(srv.url, nonce, stale, srv.proc, 2)
    finally:
        srv.stop()


def test_a_foreign_health_is_not_trusted_and_a_child_that_could_not_bind_is_seen(
    tmp_path: Path,
) -> None:
    """The race the port check cannot close: a foreign server answers /health (even
    with a made-up proof) while the child fails to bind and exits."""
    fake = Foreign(free_port(), {"status": "ok", "proof": "0" * 64})
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(2); exit(1)"])
    tokens = tmp_path / "t.tokens.json"
    tokens.write_text(json.dumps({"c1": {"token": "tok-c1"}}))
    try:
        url = f"http://127.0.0.1:{fake.httpd.server_address[1]}"
        with pytest.raises(MMTeleopError, match=r"exited with code 1.*No token was sent"):
            wait_own_server(url, new_nonce(), tokens, child, 30)
    finally:
        child.kill()
        child.wait()
        fake.close()
    assert fake.seen and all(p.startswith("/health?challenge=") for _, p, _ in fake.seen)
    assert all("tok-c1" not in json.dumps(h) + p for _, p, h in fake.seen)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT],
                         ids=["SIGTERM", "SIGHUP", "SIGINT"])  # fmt: skip
def test_a_stop_signal_to_up_stops_its_server_and_frees_the_port(
    tmp_path: Path, sig: signal.Signals
) -> None:
    port = free_port()
    proc, out = start_up(tmp_path, port)
    kids: list[int] = []
    try:
        wait_ready(proc, out)
        kids = children(proc.pid)
        assert kids, "up has no server child"
        proc.send_signal(sig)  # to up alone, not to its process group
        try:
            proc.wait(40)
        except subprocess.TimeoutExpired:
            pytest.fail(f"up still runs 40 s after {sig.name}")
        end = time.monotonic() + 15
        while any(alive(k) for k in kids) and time.monotonic() < end:
            time.sleep(0.2)
        assert not any(alive(k) for k in kids), f"{sig.name}: server child left running"
        assert port_free(port)
        assert "stopping ..." in out.read_text()
    finally:
        reap([proc.pid, *kids])


def test_a_killed_up_takes_its_server_down(tmp_path: Path) -> None:
    """SIGKILL runs no clean-up in ``up``: the child sees its parent pipe close."""
    port = free_port()
    proc, out = start_up(tmp_path, port)
    kids: list[int] = []
    try:
        wait_ready(proc, out)
        kids = children(proc.pid)
        assert kids, "up has no server child"
        proc.kill()
        proc.wait(10)
        end = time.monotonic() + 20
        while any(alive(k) for k in kids) and time.monotonic() < end:
            time.sleep(0.2)
        assert not any(alive(k) for k in kids), "the server outlived a SIGKILLed up"
        assert port_free(port)
    finally:
        reap([proc.pid, *kids])


def test_up_stops_when_its_server_dies(tmp_path: Path) -> None:
    """A dead child stops ``up`` (exit 2) instead of leaving its consoles to reconnect,
    tokens and all, to whatever takes the port next."""
    port = free_port()
    proc, out = start_up(tmp_path, port)
    kids: list[int] = []
    try:
        wait_ready(proc, out)
        kids = children(proc.pid)
        assert kids, "up has no server child"
        for k in kids:
            os.kill(k, signal.SIGKILL)
        try:
            code = proc.wait(30)
        except subprocess.TimeoutExpired:
            pytest.fail("up runs on after its server died")
        text = " ".join(out.read_text().split())
        assert code == 2 and "the server exited with code -9; up stops" in text, text
    finally:
        reap([proc.pid, *kids])


def test_the_parent_pipe_names_a_bad_descriptor_and_fires_on_close() -> None:
    from mmteleop.ownership import PARENT_FD_ENV, parent_fd, watch_parent

    assert parent_fd({}) is None
    assert parent_fd({PARENT_FD_ENV: "7"}) == 7
    with pytest.raises(ValueError, match=f"{PARENT_FD_ENV} = 'x7'"):
        parent_fd({PARENT_FD_ENV: "x7"})
    r, w = os.pipe()
    gone = threading.Event()
    watch_parent(r, gone.set)
    os.write(w, b"still here")  # data is not an ending
    assert not gone.wait(0.3)
    os.close(w)
    assert gone.wait(5.0)
