"""``kill -9`` of a real server: nothing it acknowledged is missing; a restart resumes."""

from __future__ import annotations

import json
from pathlib import Path

import httpx
import pytest
from websockets.sync.client import connect

from mmteleop.server.live.process import ServerProcess
from mmteleop.server.live.sessionlog import open_readonly
from tests.server.live.conftest import SCENARIO

pytestmark = pytest.mark.slow


def test_kill9_loses_nothing_acknowledged_and_restart_resumes(tmp_path: Path) -> None:
    """REST answers and WS acks are only sent after the log commit; run 2 resumes safely."""
    log = tmp_path / "crash.sqlite"
    srv = ServerProcess(SCENARIO, log)
    acked_rest: list[float] = []
    acked_ws: list[float] = []
    try:
        with httpx.Client(base_url=srv.url, headers=srv.headers("c2")) as http:
            for _ in range(40):
                r = http.post("/consoles/c2/request")
                assert r.status_code == 202, r.text
                acked_rest.append(r.json()["t_sent"])
        with connect(srv.url.replace("http", "ws") + "/ws") as ws:
            ws.send(json.dumps({"type": "auth", "token": srv.tokens["c3"]}))
            assert json.loads(ws.recv())["type"] == "welcome"
            for i in range(60):
                row = {"kind": "delay_row", "console_id": "c3", "t_m": 100.0 + i}
                ws.send(json.dumps({"type": "send", "dst": "S", "id": i, "msg": row}))
            while len(acked_ws) < 60:
                f = json.loads(ws.recv())
                if f["type"] == "ack":
                    acked_ws.append(100.0 + f["id"])
            srv.kill9()  # mid-session, sockets open
    finally:
        srv.stop()
    db = open_readonly(log)
    logged_t = {
        t
        for (t,) in db.execute(
            "SELECT t FROM events WHERE dir = 'in' AND kind = 'operation_request' AND src = 'c2'"
        )
    }
    assert set(acked_rest) <= logged_t
    rows = {
        json.loads(b)["t_m"]
        for (b,) in db.execute("SELECT body FROM events WHERE dir = 'in' AND kind = 'delay_row'")
    }
    assert set(acked_ws) <= rows
    last_t = db.execute("SELECT MAX(t) FROM events").fetchone()[0]
    db.close()

    srv2 = ServerProcess(SCENARIO, log)  # same log, same token file
    try:
        with httpx.Client(base_url=srv2.url, headers=srv2.headers("c1")) as http:
            assert srv2.tokens == srv.tokens  # the session's tokens are kept
            tb = http.get("/session/time").json()
            assert tb["resumed"] and tb["run"] == 2 and tb["t"] > last_t
            s = http.get("/session").json()
            assert set(s["zeta"]["o"].values()) == {0} and s["estop"] is None
            assert s["arms"]["g1"]["permitted"] == []
    finally:
        srv2.stop()


def test_a_crash_never_releases_a_standing_estop(tmp_path: Path) -> None:
    """c1 and c2 press, c2 resets, kill -9: the resumed server still holds c1's press."""
    log = tmp_path / "estop.sqlite"
    srv = ServerProcess(SCENARIO, log)
    try:
        for who in ("c1", "c2"):
            r = httpx.post(srv.url + "/safety/estop", headers=srv.headers(who), timeout=5)
            assert r.status_code == 200
        r = httpx.post(srv.url + "/safety/reset", headers=srv.headers("c2"), timeout=5)
        assert r.status_code == 200
    finally:
        srv.kill9()
    srv2 = ServerProcess(SCENARIO, log)
    try:
        health = httpx.get(srv2.url + "/health", timeout=5).json()
        assert health["estop"] is True and health["estop_by"] == ["c1"]
        s = httpx.get(srv2.url + "/session", headers=srv2.headers("c3"), timeout=5).json()
        assert s["arms"]["g1"]["estop_by"] is not None
        r = httpx.post(srv2.url + "/safety/reset", headers=srv2.headers("c2"), timeout=5)
        assert r.status_code == 403 and r.json()["code"] == "not_presser"
        r = httpx.post(srv2.url + "/safety/reset", headers=srv2.headers("c1"), timeout=5)
        assert r.status_code == 200 and r.json()["latched"] is False
    finally:
        srv2.stop()
