"""TLS end to end: ``mmteleop server --ssl-certfile/--ssl-keyfile`` and clients that
verify it (mmteleop/tls.py), with certificates made here (trustme).

The server certificate names ``localhost`` only, so ``https://localhost:P`` is the
right name and ``https://127.0.0.1:P`` (the same server) a wrong one.
"""

from __future__ import annotations

import asyncio
import os
import ssl
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
import trustme

from mmteleop.cli.serve import check_exposure, server_tls
from mmteleop.console.app.client import ClientError, ScriptedClient
from mmteleop.errors import ConfigError
from mmteleop.server.live.process import ServerProcess
from mmteleop.server.live.sessionlog import PACK_S, open_readonly
from mmteleop.tls import CA_ENV, Trust, fingerprint
from tests.server.live.conftest import SCENARIO

pytestmark = pytest.mark.slow


@dataclass
class TlsServer:
    server: ServerProcess
    ca_file: Path
    other_ca_file: Path
    pin: str

    @property
    def url(self) -> str:  # the name on the certificate
        return f"https://localhost:{self.server.port}"

    @property
    def wrong_name_url(self) -> str:
        return f"https://127.0.0.1:{self.server.port}"


@pytest.fixture(scope="module")
def tls(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TlsServer]:
    tmp = tmp_path_factory.mktemp("tls")
    ca, other = trustme.CA(), trustme.CA()
    cert = ca.issue_cert("localhost")
    cert.private_key_and_cert_chain_pem.write_to_path(str(tmp / "server.pem"))
    ca.cert_pem.write_to_path(str(tmp / "ca.pem"))
    other.cert_pem.write_to_path(str(tmp / "other.pem"))
    wait = ssl.create_default_context(cafile=str(tmp / "ca.pem"))
    wait.check_hostname = False  # the process helper waits on 127.0.0.1
    # The test scenario, its second sub-task lasting 10 minutes: the module's tests
    # join one after another, each while the session still runs.
    text = SCENARIO.read_text().replace("duration_s = 20.0", "duration_s = 600.0")
    head, _, last = text.rpartition("t_end = 20.0")
    (tmp / "tls.toml").write_text(head + "t_end = 600.0" + last)
    srv = ServerProcess(tmp / "tls.toml", tmp / "s.sqlite",
                        "--ssl-certfile", str(tmp / "server.pem"), verify=wait)  # fmt: skip
    der = ssl.PEM_cert_to_DER_cert(cert.cert_chain_pems[0].bytes().decode())
    try:
        yield TlsServer(srv, tmp / "ca.pem", tmp / "other.pem", fingerprint(der))
    finally:
        srv.stop()


def test_server_serves_only_tls(tls: TlsServer) -> None:
    assert "https://127.0.0.1" in tls.server.stderr.read_text()  # the printed URLs
    with httpx.Client(verify=ssl.create_default_context(cafile=str(tls.ca_file))) as http:
        assert http.get(tls.url + "/health").status_code == 200
        assert http.get(tls.url + "/").status_code == 200
    with pytest.raises(httpx.HTTPError):  # plain HTTP on the TLS port is not served
        httpx.get(f"http://localhost:{tls.server.port}/health", timeout=5.0)


async def test_scripted_consoles_join_over_tls(tls: TlsServer) -> None:
    """Three consoles (CA file, pin, CA file) request, command and get executions back."""
    trusts = {"c1": Trust(ca_file=tls.ca_file), "c2": Trust(pin_sha256=tls.pin),
              "c3": Trust(ca_file=tls.ca_file)}  # fmt: skip
    ctx = ssl.create_default_context(cafile=str(tls.ca_file))
    t_now = httpx.get(tls.url + "/session", headers=tls.server.headers("c1"), verify=ctx).json()
    until = float(t_now["time_base"]["t"]) + 8.0  # session time [s]
    clients = [ScriptedClient(tls.url, c, tls.server.tokens[c], duration_s=until, trust=t)
               for c, t in trusts.items()]  # fmt: skip
    stats = await asyncio.wait_for(asyncio.gather(*(c.run() for c in clients)), 120.0)
    executed = 0
    for _ in range(int(PACK_S / 0.5) + 4):  # derived rows reach the disk once packed
        await asyncio.sleep(0.5)
        db = open_readonly(tls.server.log)
        executed = db.execute("SELECT COUNT(*) FROM events WHERE dir = 'emit' AND src = 'g1' "
                              "AND kind = 'execution_report'").fetchone()[0]  # fmt: skip
        db.close()
        if executed:
            break
    assert executed > 0
    for c, st in zip(trusts, stats, strict=True):
        assert st.connects >= 1 and st.sent["operation_request"] >= 1, (c, st)
        assert st.received["grant"] > 0, (c, st.received)
        assert st.sent["command_sequence"] > 0 and st.acked > 0, (c, st)
        assert st.received["state_sample"] > 0, (c, st.received)  # the arm's states back


def _scripted(url: str, token: str, *trust: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "mmteleop.cli", "scripted", "--operator", "c1", "--server", url,
         "--token", token, "--duration", "1", *trust],
        capture_output=True, text=True, timeout=180,
        env={k: v for k, v in os.environ.items() if not k.startswith("MMTELEOP_")},
    )  # fmt: skip


def _one_line(run: subprocess.CompletedProcess[str]) -> str:
    assert run.returncode == 2, (run.returncode, run.stdout, run.stderr)
    lines = [ln for ln in run.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in run.stderr, run.stderr
    return lines[0]


@pytest.mark.parametrize(
    "case", ["untrusted", "wrong_ca", "wrong_host", "wrong_pin", "ca_for_http"]
)
def test_refusals_are_one_line(tls: TlsServer, case: str) -> None:
    tok = tls.server.tokens["c1"]
    url, opts = {
        "untrusted": (tls.url, []),
        "wrong_ca": (tls.url, ["--ca-file", str(tls.other_ca_file)]),
        "wrong_host": (tls.wrong_name_url, ["--ca-file", str(tls.ca_file)]),
        "wrong_pin": (tls.url, ["--pin-sha256", "ab" * 32]),
        "ca_for_http": (f"http://localhost:{tls.server.port}", ["--ca-file", str(tls.ca_file)]),
    }[case]
    line = _one_line(_scripted(url, tok, *opts))
    expect = {
        "untrusted": "certificate was refused",
        "wrong_ca": "certificate was refused",
        "wrong_host": "certificate was refused",
        "wrong_pin": "is not the pinned",
        "ca_for_http": "not https://",
    }[case]
    assert expect in line, line
    if case == "wrong_host":
        assert "127.0.0.1" in line  # names the mismatch


async def test_client_refusal_is_final_not_retried(tls: TlsServer) -> None:
    c = ScriptedClient(tls.url, "c1", tls.server.tokens["c1"], duration_s=1.0,
                       trust=Trust(ca_file=tls.other_ca_file))  # fmt: skip
    with pytest.raises(ClientError, match="certificate was refused"):
        await asyncio.wait_for(c.run(), 30.0)
    assert c.stats.connects == 0 and len(c.stats.reconnect_waits) == 0


def test_exposure_rules(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Beyond loopback without TLS: refused, or allowed with a warning (nothing bound here)."""
    check_exposure("127.0.0.2", None, tls=False, allow_insecure=False)  # loopback: fine
    check_exposure("192.0.2.10", None, tls=True, allow_insecure=False)  # TLS: fine
    with pytest.raises(ConfigError, match="--allow-insecure"):
        check_exposure("192.0.2.10", None, tls=False, allow_insecure=False)
    with pytest.raises(ConfigError, match="Foxglove"):
        check_exposure("127.0.0.1", "0.0.0.0", tls=True, allow_insecure=False)
    check_exposure("0.0.0.0", None, tls=False, allow_insecure=True)
    assert "WARNING" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="cannot load"):
        server_tls(tmp_path / "missing.pem", None)
    with pytest.raises(ConfigError, match="needs --ssl-certfile"):
        server_tls(None, tmp_path / "key.pem")


def test_server_cli_refuses_clear_text_beyond_loopback(tmp_path: Path) -> None:
    run = subprocess.run(
        [sys.executable, "-m", "mmteleop.cli", "server", str(SCENARIO), "--host", "192.0.2.10",
         "--log", str(tmp_path / "s.sqlite")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 2
    assert "--allow-insecure" in run.stdout + run.stderr
    assert not (tmp_path / "s.sqlite").exists()  # refused before anything started


def test_browser_console_joins_over_tls(tls: TlsServer, monkeypatch: pytest.MonkeyPatch) -> None:
    """A console app (viser page, watched: the scenario's behaviour operates it) joins the
    TLS server with its trust from the environment, commands and gets the arm's states,
    and registers its page on the overview over TLS."""
    from mmteleop.console.app.viser_app import ConsoleApp
    from tests.e2e.conftest import running_consoles

    monkeypatch.setenv(CA_ENV, str(tls.ca_file))
    app = ConsoleApp(tls.url, "c2", tls.server.tokens["c2"], port=0, low_poly=True,
                     scripted=True)  # fmt: skip
    ctx = ssl.create_default_context(cafile=str(tls.ca_file))
    with running_consoles(tls.server, [app]):
        end = time.monotonic() + 60
        st = app.client.stats
        while time.monotonic() < end and not (
            st.sent["command_sequence"] > 0 and st.received["state_sample"] > 0 and st.acked > 0
        ):
            time.sleep(0.5)
        listed = httpx.get(tls.url + "/overview/consoles", headers=tls.server.headers("c1"),
                           verify=ctx).json()  # fmt: skip
    assert st.connects >= 1 and st.sent["operation_request"] >= 1, (st.sent, st.received)
    assert st.sent["command_sequence"] > 0 and st.acked > 0, st
    assert st.received["state_sample"] > 0, st.received
    assert "c2" in listed, listed
