"""``mmteleop up`` over TLS: its server serves only ``https://``/``wss://`` with the
given certificate, and ``up`` and its consoles verify it (``--ca-file``/``--pin-sha256``,
``--server-name``); certificates made here (trustme). Real ``up`` processes.

* With the right CA, the scripted consoles of ``up`` join over wss, request, command,
  and the arm executes (the session log says so); the printed URLs are ``https://``
  with the certificate's name.
* With another CA, ``up`` stops with one line before any token is sent (its consoles
  never start).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
import trustme

from mmteleop.server.live.process import free_port
from mmteleop.server.live.sessionlog import open_readonly
from tests.server.live.conftest import SCENARIO

pytestmark = pytest.mark.slow

READY = "Ctrl-C stops everything."


@dataclass
class Certs:
    server_pem: Path
    ca: Path
    other_ca: Path


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Certs:
    tmp = tmp_path_factory.mktemp("up_tls")
    ca, other = trustme.CA(), trustme.CA()
    ca.issue_cert("localhost").private_key_and_cert_chain_pem.write_to_path(
        str(tmp / "server.pem")
    )
    ca.cert_pem.write_to_path(str(tmp / "ca.pem"))
    other.cert_pem.write_to_path(str(tmp / "other.pem"))
    return Certs(tmp / "server.pem", tmp / "ca.pem", tmp / "other.pem")


def _up(tmp: Path, port: int, certs: Certs, ca: Path) -> tuple[subprocess.Popen[bytes], Path]:
    out = tmp / "up.out"
    cmd = [sys.executable, "-m", "mmteleop.cli", "up", str(SCENARIO), "--port", str(port),
           "--log", str(tmp / "s.sqlite"), "--scripted", "c1,c2,c3",
           "--ssl-certfile", str(certs.server_pem), "--ca-file", str(ca),
           "--server-name", "localhost"]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if not k.startswith("MMTELEOP_")}
    with out.open("wb") as f:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=f,
                                stderr=subprocess.STDOUT, start_new_session=True,
                                env={**env, "PYTHONUNBUFFERED": "1"})  # fmt: skip
    return proc, out


@pytest.fixture
def stopper() -> Iterator[list[subprocess.Popen[bytes]]]:
    procs: list[subprocess.Popen[bytes]] = []
    yield procs
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(10)


def _count(log: Path, sql: str) -> int:
    if not log.exists():
        return 0
    db = open_readonly(log)
    try:
        return int(db.execute(sql).fetchone()[0])
    finally:
        db.close()


def test_up_serves_tls_and_its_consoles_command_over_wss(
    tmp_path: Path, certs: Certs, stopper: list[subprocess.Popen[bytes]]
) -> None:
    port = free_port()
    proc, out = _up(tmp_path, port, certs, certs.ca)
    stopper.append(proc)
    end = time.monotonic() + 150
    while READY not in out.read_text(errors="replace"):
        assert proc.poll() is None, out.read_text()
        assert time.monotonic() < end, out.read_text()
        time.sleep(0.5)
    text = out.read_text()
    assert f"Overview: https://localhost:{port}/" in text, text
    log = tmp_path / "s.sqlite"
    commands = ("SELECT COUNT(DISTINCT src) FROM events WHERE dir = 'in' "
                "AND kind = 'command_sequence'")  # fmt: skip
    executed = ("SELECT COUNT(*) FROM events WHERE dir = 'emit' "
                "AND kind = 'execution_report'")  # fmt: skip
    end = time.monotonic() + 60
    while (_count(log, commands) < 1 or _count(log, executed) < 1) and time.monotonic() < end:
        assert proc.poll() is None, out.read_text()
        time.sleep(0.5)
    assert _count(log, commands) >= 1, out.read_text()
    assert _count(log, executed) >= 1, out.read_text()
    # the port speaks only TLS: the consoles' commands went over wss
    with pytest.raises(httpx.HTTPError):
        httpx.get(f"http://localhost:{port}/health", timeout=5.0)

def test_up_refuses_a_server_certificate_of_another_ca(
    tmp_path: Path, certs: Certs, stopper: list[subprocess.Popen[bytes]]
) -> None:
    proc, out = _up(tmp_path, free_port(), certs, certs.other_ca)
    stopper.append(proc)
    assert proc.wait(150) == 2, out.read_text()
    text = out.read_text()
    # (the server child prints its own start lines to the same output)
    lines = [ln for ln in text.splitlines() if "error" in ln.lower()]
    assert "Traceback" not in text, text
    assert len(lines) == 1, text
    assert lines[0].startswith("error: https://localhost:"), text
    assert "certificate was refused" in lines[0] and "No token was sent" in lines[0], text
    assert "console c1" not in text
