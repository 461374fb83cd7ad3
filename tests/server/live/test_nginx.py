"""The shipped nginx example (deploy/nginx/mmteleop.conf) works: TLS at nginx, the
server on loopback in clear text, consoles joining over wss through it.

The test runs Debian's nginx (``nginx-light``, installed by scripts/test) on the
shipped file itself, only the values it marks "example" replaced (port, name,
certificate, upstream port), with a certificate for ``localhost`` from a test CA
(trustme). Skipped when nginx is not installed.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import socket
import ssl
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
import trustme

from mmteleop.console.app.client import ScriptedClient
from mmteleop.server.live.process import ServerProcess, free_port
from mmteleop.server.live.sessionlog import open_readonly
from mmteleop.tls import Trust
from tests.server.live.conftest import SCENARIO

pytestmark = pytest.mark.slow

SITE = Path(__file__).resolve().parents[3] / "deploy" / "nginx" / "mmteleop.conf"
NGINX = shutil.which("nginx") or ("/usr/sbin/nginx" if Path("/usr/sbin/nginx").exists() else None)


@dataclass
class Front:
    server: ServerProcess
    url: str  # through nginx
    ca: Path
    access_log: Path


def _site(port: int, upstream: int, cert: Path, key: Path) -> str:
    """The shipped site with the test's values in place of the marked examples."""
    text = SITE.read_text()
    for old, new in (
        ("listen 443 ssl;", f"listen 127.0.0.1:{port} ssl;"),
        ("server_name teleop.example.org;", "server_name localhost;"),
        ("/etc/mmteleop/fullchain.pem", str(cert)),
        ("/etc/mmteleop/privkey.pem", str(key)),
        ("proxy_pass http://127.0.0.1:8000;", f"proxy_pass http://127.0.0.1:{upstream};"),
    ):
        assert text.count(old) == 1, f"{SITE.name} no longer holds {old!r}"
        text = text.replace(old, new)
    return text


def _wait_tls(port: int, proc: subprocess.Popen[bytes], log: Path) -> None:
    end = time.monotonic() + 20
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"nginx exited {proc.returncode}: {log.read_text()}")
        try:
            with socket.create_connection(("127.0.0.1", port), 1):
                return
        except OSError:
            time.sleep(0.1)
    raise RuntimeError(f"nginx not listening after 20 s: {log.read_text()}")


@pytest.fixture(scope="module")
def front(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Front]:
    if NGINX is None:
        pytest.skip("nginx is not installed (Debian: apt-get install nginx-light; scripts/test "
                    "installs it when run as root)")  # fmt: skip
    tmp = tmp_path_factory.mktemp("nginx")
    ca = trustme.CA()
    cert = ca.issue_cert("localhost")
    cert.cert_chain_pems[0].write_to_path(str(tmp / "fullchain.pem"))
    cert.private_key_pem.write_to_path(str(tmp / "privkey.pem"))
    ca.cert_pem.write_to_path(str(tmp / "ca.pem"))
    port = free_port()
    url = f"https://localhost:{port}"
    text = SCENARIO.read_text().replace("duration_s = 20.0", "duration_s = 600.0")
    head, _, last = text.rpartition("t_end = 20.0")
    (tmp / "s.toml").write_text(head + "t_end = 600.0" + last)
    srv = ServerProcess(tmp / "s.toml", tmp / "s.sqlite",
                        env={"MMTELEOP_ALLOWED_ORIGINS": json.dumps([url])})  # fmt: skip
    (tmp / "site.conf").write_text(_site(port, srv.port, tmp / "fullchain.pem",
                                         tmp / "privkey.pem"))  # fmt: skip
    # A minimal main file around the site, as /etc/nginx/nginx.conf includes sites-enabled;
    # one process as this user, its files in tmp.
    main = f"""
daemon off;
master_process off;
pid {tmp}/nginx.pid;
error_log {tmp}/error.log info;
events {{ worker_connections 64; }}
http {{
    access_log {tmp}/access.log;
    client_body_temp_path {tmp}/body;
    proxy_temp_path {tmp}/proxy;
    fastcgi_temp_path {tmp}/fastcgi;
    uwsgi_temp_path {tmp}/uwsgi;
    scgi_temp_path {tmp}/scgi;
    include {tmp}/site.conf;
}}
"""
    (tmp / "nginx.conf").write_text(main)
    args = ["-c", str(tmp / "nginx.conf"), "-p", str(tmp), "-e", str(tmp / "error.log")]
    test = subprocess.run([NGINX, "-t", *args], capture_output=True, text=True)
    assert test.returncode == 0, test.stderr  # the shipped site passes nginx -t
    proc = subprocess.Popen([NGINX, *args])
    try:
        _wait_tls(port, proc, tmp / "error.log")
        yield Front(srv, url, tmp / "ca.pem", tmp / "access.log")
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        srv.stop()


def test_pages_and_api_through_nginx(front: Front) -> None:
    ctx = ssl.create_default_context(cafile=str(front.ca))
    with httpx.Client(verify=ctx) as http:
        assert http.get(front.url + "/health").status_code == 200
        assert http.get(front.url + "/").status_code == 200
        assert http.get(front.url + "/static/overview.js").status_code == 200
        who = http.get(front.url + "/auth/whoami", headers=front.server.headers("c1"))
        assert who.status_code == 200 and who.json()["console_id"] == "c1"
        # the overview page's origin (the public one) may call the API
        r = http.get(front.url + "/session", headers={**front.server.headers("c1"),
                                                      "Origin": front.url})  # fmt: skip
        assert r.status_code == 200, r.text


def _executions(log: Path) -> int:
    db = open_readonly(log)
    try:
        return int(db.execute("SELECT COUNT(*) FROM events WHERE dir = 'emit' AND src = 'g1' "
                              "AND kind = 'execution_report'").fetchone()[0])  # fmt: skip
    finally:
        db.close()


async def test_consoles_join_over_wss_through_nginx(front: Front) -> None:
    """Three scripted consoles (CA file) join through nginx, request, command, and the
    arm's states and executions come back."""
    ctx = ssl.create_default_context(cafile=str(front.ca))
    async with httpx.AsyncClient(verify=ctx) as http:
        t = (await http.get(front.url + "/session", headers=front.server.headers("c1"))).json()
    until = float(t["time_base"]["t"]) + 12.0
    trust = Trust(ca_file=front.ca)
    clients = [ScriptedClient(front.url, c, front.server.tokens[c], duration_s=until, trust=trust)
               for c in ("c1", "c2", "c3")]  # fmt: skip
    stats = await asyncio.wait_for(asyncio.gather(*(c.run() for c in clients)), 120.0)
    for c, st in zip(("c1", "c2", "c3"), stats, strict=True):
        assert st.connects >= 1 and st.sent["operation_request"] >= 1, (c, st)
        assert st.received["grant"] > 0, (c, st.received)
        assert st.sent["command_sequence"] > 0 and st.acked > 0, (c, st)
        assert st.received["state_sample"] > 0, (c, st.received)
    end = time.monotonic() + 15.0  # the arm reports a chunk once it has run and settled
    while _executions(front.server.log) == 0 and time.monotonic() < end:
        await asyncio.sleep(0.5)
    assert _executions(front.server.log) > 0
    # nginx upgraded the WebSocket (101) rather than the server being reached otherwise
    assert '"GET /ws HTTP/1.1" 101' in front.access_log.read_text()
