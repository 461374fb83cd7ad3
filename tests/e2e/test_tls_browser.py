"""A person's browser console over TLS, with real processes (docs/deployment.md, "TLS").

``mmteleop server --ssl-certfile`` serves the hand-over scenario (c1 operates g1 in
sub-task 0) over HTTPS/WSS only, with a certificate for ``localhost`` made here by a
test CA (trustme). ``mmteleop console --operator c1 --ca-file CA`` joins it over wss
from its own process; its page is opened in Debian chromium (Playwright), the person
requests control, moves joint 1, presses Send, and the arm's executions of c1's
commands come back (the session log). ``mmteleop console`` with another CA, or with
a host name the certificate does not hold, stops with one clear line.
"""

from __future__ import annotations

import os
import re
import signal
import ssl
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import trustme

from mmteleop.server.live.process import ServerProcess
from mmteleop.server.live.sessionlog import open_readonly
from tests.e2e.conftest import SCENARIO

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@dataclass
class Tls:
    server: ServerProcess
    ca: Path
    other_ca: Path

    @property
    def url(self) -> str:  # the name on the certificate
        return f"https://localhost:{self.server.port}"


@pytest.fixture(scope="module")
def tls(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Tls]:
    tmp = tmp_path_factory.mktemp("tls_browser")
    ca, other = trustme.CA(), trustme.CA()
    ca.issue_cert("localhost").private_key_and_cert_chain_pem.write_to_path(
        str(tmp / "server.pem")
    )
    ca.cert_pem.write_to_path(str(tmp / "ca.pem"))
    other.cert_pem.write_to_path(str(tmp / "other.pem"))
    wait = ssl.create_default_context(cafile=str(tmp / "ca.pem"))
    wait.check_hostname = False  # the process helper waits on 127.0.0.1
    srv = ServerProcess(SCENARIO, tmp / "session.sqlite", "--ssl-certfile",
                        str(tmp / "server.pem"), verify=wait)  # fmt: skip
    try:
        yield Tls(srv, tmp / "ca.pem", tmp / "other.pem")
    finally:
        srv.stop()


def _console(tls: Tls, url: str, ca: Path, out: Path) -> subprocess.Popen[bytes]:
    """``mmteleop console --operator c1`` on any free port, its trust from ``--ca-file``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MMTELEOP_")}
    env["MMTELEOP_TOKEN"] = tls.server.tokens["c1"]  # not on the command line
    cmd = [sys.executable, "-m", "mmteleop.cli", "console", "--operator", "c1", "--server", url,
           "--ca-file", str(ca), "--port", "0", "--low-poly"]  # fmt: skip
    with out.open("wb") as f:
        return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=f,
                                stderr=subprocess.STDOUT, start_new_session=True,
                                env={**env, "PYTHONUNBUFFERED": "1"})  # fmt: skip


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)  # Ctrl-C: the console's clean stop
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def _count(log: Path, sql: str, *args: object) -> int:
    db = open_readonly(log)
    try:
        return int(db.execute(sql, args).fetchone()[0])
    finally:
        db.close()


COMMANDS = "SELECT COUNT(*) FROM events WHERE dir = 'in' AND src = ? AND kind = ?"
EXECUTIONS = ("SELECT COUNT(*) FROM events WHERE dir = 'emit' AND src = 'g1' "
              "AND dst = ? AND kind = 'execution_report'")  # fmt: skip


def test_browser_console_joins_a_tls_server(
    browser: Any, tls: Tls, tmp_path: Path
) -> None:
    out = tmp_path / "console.out"
    proc = _console(tls, tls.url, tls.ca, out)
    try:
        end = time.monotonic() + 120
        found = None
        while found is None:
            assert proc.poll() is None, out.read_text()
            assert time.monotonic() < end, out.read_text()
            found = re.search(r"console c1: (http://127\.0\.0\.1:\d+/\S*)\s+\(server (\S+)\)",
                              out.read_text(errors="replace"))  # fmt: skip
            time.sleep(0.3)
        page_url, server_url = found.group(1), found.group(2)
        assert server_url == tls.url
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(page_url)
        page.get_by_role("button", name="Request control").wait_for(timeout=60_000)
        page.get_by_role("button", name="Request control").click()
        page.get_by_text("granted").wait_for(timeout=30_000)
        page.get_by_text("holding control").wait_for(timeout=10_000)
        log = tls.server.log
        before = _count(log, COMMANDS, "c1", "command_sequence")
        executed = _count(log, EXECUTIONS, "c1")
        box = page.locator('input[class*="NumberInput"]').first
        box.fill("0.3")
        box.press("Enter")
        send = page.get_by_role("button", name="Send")
        end = time.monotonic() + 10
        while not send.is_enabled() and time.monotonic() < end:
            time.sleep(0.1)
        time.sleep(1.0)  # the console's panel takes the new target (GUI round trip)
        send.click()
        end = time.monotonic() + 30
        while time.monotonic() < end and not (
            _count(log, COMMANDS, "c1", "command_sequence") > before
            and _count(log, EXECUTIONS, "c1") > executed
        ):
            time.sleep(0.3)
        assert _count(log, COMMANDS, "c1", "operation_request") >= 1
        assert _count(log, COMMANDS, "c1", "command_sequence") > before, out.read_text()
        assert _count(log, EXECUTIONS, "c1") > executed, out.read_text()
        page.close()
    finally:
        _stop(proc)


@pytest.mark.parametrize("case", ["wrong_ca", "wrong_host"])
def test_console_refuses_a_wrong_certificate_in_one_line(
    tls: Tls, tmp_path: Path, case: str
) -> None:
    """Another CA, or ``127.0.0.1`` (not on the certificate): one line, exit code 2,
    and no console page is served."""
    url, ca = {
        "wrong_ca": (tls.url, tls.other_ca),
        "wrong_host": (f"https://127.0.0.1:{tls.server.port}", tls.ca),
    }[case]
    out = tmp_path / "console.out"
    proc = _console(tls, url, ca, out)
    try:
        assert proc.wait(120) == 2, out.read_text()
    finally:
        _stop(proc)
    text = out.read_text()
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in text, text
    assert lines[0].startswith(f"error: {url}: the server's TLS certificate was refused"), text
    if case == "wrong_host":
        assert "127.0.0.1" in lines[0].split("refused", 1)[1], text  # names the mismatch
    assert "console c1:" not in text
