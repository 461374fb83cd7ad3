"""Restart and vanishing really resume or stop (issue 12, items 6 and 7)."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mmteleop.console.app.client import Backoff
from mmteleop.messages import DelayEcho
from mmteleop.server.live.process import ServerProcess
from tests.server.live.conftest import SCENARIO, Live, auth


async def test_past_the_duration_commands_get_session_ended(live: Live) -> None:
    """After duration_s (20 s) a command is 409 session_ended, and /health says ended."""
    live.attach("c1")
    live.advance(20.2)
    r = await live.http.post("/consoles/c1/request", headers=auth("c1"))
    assert r.status_code == 409 and r.json()["code"] == "session_ended", r.text
    assert "ended at t = 20 s" in r.json()["detail"]
    h = (await live.http.get("/health")).json()
    assert h["status"] == "ended" and h["duration_s"] == 20.0


async def test_echoes_of_warm_up_probes_are_discarded(live: Live) -> None:
    """The node's probes answered in the first warmup_s after a connect are not samples."""
    box = live.attach("c1")
    eng = live.state.engine

    def probe(t_send: float) -> dict:
        (p,) = [m for f in box if (m := json.loads(f).get("msg", {})).get("kind") ==
                "delay_probe" and m["t_send"] == pytest.approx(t_send)]  # fmt: skip
        return p

    def answer(p: dict, t: float) -> None:
        live.advance(t)
        echo = DelayEcho(sender="S", receiver="c1", probe_id=p["probe_id"],
                         t_send=p["t_send"], t_recv=t, t_reply=t)  # fmt: skip
        eng.ingress("c1", "S", echo, t)

    live.advance(2.06)
    early = [probe(0.0), probe(1.0)]
    answer(probe(2.0), 2.06)  # past the warm-up: answered in time
    for p in early:  # a console busy compiling answers its first probes 2-3 s late
        answer(p, 3.0)
    live.advance(3.06)
    answer(probe(3.0), 3.06)
    live.advance(eng.t + 0.5)
    est = eng.node.delays.to_dict()
    assert est["T'_u"]["c1"] < 0.5 and est["T'_d"]["c1"] < 0.5  # no stall kept
    assert eng.log.count("dir = 'event' AND kind = 'warmup_echo_discarded'") == 2


def test_backoff_doubles_to_its_cap_with_jitter_and_resets() -> None:
    b = Backoff(initial_s=0.2, max_s=5.0, jitter=0.25, rng=random.Random(1))
    seq = [b.next() for _ in range(8)]
    nominal = [0.2, 0.4, 0.8, 1.6, 3.2, 5.0, 5.0, 5.0]
    for got, want in zip(seq, nominal, strict=True):
        assert want * 0.75 <= got <= want * 1.25
    b.reset()
    assert b.next() <= 0.25


def _scripted(srv: ServerProcess, console: str, duration: float) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "mmteleop.cli", "scripted", "--server", srv.url,
           "--operator", console, "--token", srv.tokens[console],
           "--duration", str(duration)]  # fmt: skip
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})  # fmt: skip


@pytest.mark.slow
def test_a_scripted_client_reconnects_after_a_restart_and_stops_on_sigint(
    tmp_path: Path,
) -> None:
    """Server killed and restarted on the same log and port: the client reconnects
    (with backoff), syncs its clock afresh and commands again; SIGINT ends it cleanly."""
    log = tmp_path / "r.sqlite"
    srv = ServerProcess(SCENARIO, log)
    client = _scripted(srv, "c1", 1e6)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and _count(log, "c1") < 5:
            time.sleep(0.5)
        assert _count(log, "c1") >= 5
        srv.kill9()
        time.sleep(2.0)  # the client retries against a dead port meanwhile
        srv2 = ServerProcess(SCENARIO, log, port=srv.port)
        try:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and _count(log, "c1", 2) < 5:
                time.sleep(0.5)
            assert _count(log, "c1", 2) >= 5, client.stderr
            client.send_signal(signal.SIGINT)
            out, err = client.communicate(timeout=15)
        finally:
            srv2.stop()
    finally:
        if client.poll() is None:
            client.kill()
            client.communicate(timeout=10)
        srv.stop()
    assert client.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["connects"] >= 2 and len(summary["reconnect_waits_s"]) >= 2
    assert summary["warm_up_s"] is not None


def _count(log: Path, src: str, run: int | None = None) -> int:
    """Messages from ``src`` in the log (of run ``run``): probes, rows, requests..."""
    from mmteleop.server.live.sessionlog import open_readonly

    try:
        db = open_readonly(log)
    except Exception:
        return 0
    try:
        sql = "SELECT COUNT(*) FROM events WHERE dir = 'in' AND src = ?"
        args: tuple[object, ...] = (src,)
        if run is not None:
            sql += " AND run = ?"
            args += (run,)
        return int(db.execute(sql, args).fetchone()[0])
    except Exception:
        return 0
    finally:
        db.close()


def test_lag_figures_are_windowed_beside_the_max_since_start() -> None:
    """A start-up peak stays in max_since_start_s but not in the recent window's max."""
    from mmteleop.server.live.faults import LagStats

    lag = LagStats(window_s=10.0)
    lag.add(0.0, 5.3, 0.02)  # a first-start stall
    for i in range(1, 2000):
        lag.add(i * 0.01, 0.0005 if i != 1900 else 0.012, 0.02)
    s = lag.summary()
    assert s["max_since_start_s"] == 5.3
    assert s["max_s"] == 0.012 and s["p50_s"] == 0.0005 and s["late"] == 1


# A kernel compile or model load on the loop stalls it for seconds (5 s on a first
# start, test above); scheduling noise of a loaded 2-core machine stays far below this.
STALL_S = 0.5


@pytest.mark.slow
def test_a_fresh_machine_compiles_before_serving(tmp_path: Path) -> None:
    """Empty numba cache: the server compiles and loads before it answers /health, so no
    item runs late, and a scripted console warms up before it connects (no stall in T_d)."""
    import httpx

    cache = {"NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    srv = ServerProcess(SCENARIO, tmp_path / "w.sqlite", env=cache)
    try:
        h = httpx.get(srv.url + "/health", timeout=5).json()
        assert h["status"] == "ok" and h["lag"]["max_since_start_s"] < STALL_S, h["lag"]
        cmd = [sys.executable, "-m", "mmteleop.cli", "scripted", "--server", srv.url,
               "--operator", "c1", "--token", srv.tokens["c1"], "--duration", "8"]  # fmt: skip
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=240,
                             env={**os.environ, **cache}).stdout  # fmt: skip
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["connects"] == 1 and summary["warm_up_s"] > 0
        h = httpx.get(srv.url + "/health", timeout=5).json()
        assert h["lag"]["max_since_start_s"] < STALL_S, h["lag"]
        d = httpx.get(srv.url + "/session/delays", headers=srv.headers("c1"), timeout=5).json()
        t_d = d["estimated"]["T_d"]["c1"]["g1"]  # configured 0.08 +- 0.01 s
        assert t_d < 0.2, d["estimated"]
    finally:
        srv.stop()
