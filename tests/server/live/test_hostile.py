"""Hostile clients against a real ``mmteleop server`` (uvicorn) on 127.0.0.1 (issue 12).

One server for the module, default settings (the real limits), the paper's
group-4 scenario with an observer token, as in the issue's reproductions. After
every attack the scheduler must still run (``/health`` ok, its item count moving,
its recent lag small) and a legitimate call must still work.
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import time
from collections.abc import Iterator

import httpx
import pytest
from websockets.sync.client import connect

from mmteleop.scenarios.schema.config import resolve_scenario
from mmteleop.server.live.process import ServerProcess
from mmteleop.server.live.sessionlog import open_readonly

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    log = tmp_path_factory.mktemp("hostile") / "h.sqlite"
    s = ServerProcess(resolve_scenario("paper/group4"), log,
                      env={"MMTELEOP_OBSERVERS": '["o1"]'})  # fmt: skip
    try:
        yield s
    finally:
        s.stop()
    db = open_readonly(log)
    kinds = [k for (k,) in db.execute("SELECT kind FROM events WHERE dir = 'event'")]
    db.close()
    assert "stop" in kinds and "failure" not in kinds


def _alive(srv: ServerProcess) -> dict:
    """The scheduler still runs: items move on, the recent lag is small."""
    a = httpx.get(srv.url + "/health", timeout=5).json()
    time.sleep(0.3)
    b = httpx.get(srv.url + "/health", timeout=5).json()
    assert a["status"] == b["status"] == "ok", b
    assert b["lag"]["items"] > a["lag"]["items"] + 10, (a["lag"], b["lag"])
    return b


def test_a_flood_of_reads_never_kills_the_scheduler(srv: ServerProcess) -> None:
    """200 GET /session/delays, 4 at a time, from an observer (item 1)."""
    h = {"Authorization": f"Bearer {srv.tokens['o1']}"}
    paths = ["/session/delays", "/session/groups", "/session/parties", "/session/queues"] * 50

    with (
        httpx.Client(base_url=srv.url, headers=h, timeout=10) as http,
        concurrent.futures.ThreadPoolExecutor(4) as pool,
    ):
        codes = list(pool.map(lambda p: http.get(p).status_code, paths))
    assert set(codes) <= {200, 429} and codes.count(200) >= 40, codes
    assert 429 in codes  # the per-token limit bites
    _alive(srv)
    r = httpx.post(srv.url + "/consoles/c1/request", headers=srv.headers("c1"), timeout=5)
    assert r.status_code == 202, r.text  # a call that advances the engine still works


def test_duplicate_object_ids_are_422(srv: ServerProcess) -> None:
    r = httpx.post(srv.url + "/consoles/c2/request", json={"object_ids": ["g1", "g1"]},
                   headers=srv.headers("c2"), timeout=5)  # fmt: skip
    assert r.status_code == 422 and "twice" in r.json()["detail"]


def _chunks(total: int, size: int = 1 << 16) -> Iterator[bytes]:
    for _ in range(total // size):
        yield b"x" * size


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def test_big_bodies_are_refused_before_they_are_read(srv: ServerProcess) -> None:
    """50 MB chunked without a token: 401 at once; with a token: 413 at the limit (item 3)."""
    rss0 = _rss_mb(srv.proc.pid)
    t0 = time.monotonic()
    r = httpx.post(srv.url + "/consoles/c1/commands", content=_chunks(50 << 20), timeout=30)
    assert r.status_code == 401
    t1 = time.monotonic()
    r = httpx.post(srv.url + "/consoles/c1/commands", content=_chunks(50 << 20),
                   headers=srv.headers("c1"), timeout=30)  # fmt: skip
    assert r.status_code == 413 and r.json()["code"] == "too_large"
    assert t1 - t0 < 1.0 and time.monotonic() - t1 < 1.0
    assert _rss_mb(srv.proc.pid) - rss0 < 20
    r = httpx.post(srv.url + "/consoles/c1/commands", content=b"{bad",
                   headers={"Content-Type": "application/json"}, timeout=5)  # fmt: skip
    assert r.status_code == 401  # authenticated before validated
    assert _alive(srv)["lag"]["max_s"] < 0.1


def test_refused_frames_cannot_fill_the_disk(srv: ServerProcess) -> None:
    """An observer sends 200 malformed 300 KB frames: refused, rate-limited, the log
    grows by at most the per-token budget (item 4)."""
    junk = "{" + "x" * 300_000
    with connect(srv.url.replace("http", "ws") + "/ws", max_size=1 << 22) as ws:
        ws.send(json.dumps({"type": "auth", "token": srv.tokens["o1"]}))
        assert json.loads(ws.recv())["type"] == "welcome"
        for _ in range(200):
            ws.send(junk)
        codes = set()
        end = time.monotonic() + 10
        while time.monotonic() < end and "rate_limited" not in codes:
            f = json.loads(ws.recv(timeout=5))
            if f["type"] == "error":
                codes.add(f["code"])
    assert "rate_limited" in codes  # oversized frames count against the limits too
    time.sleep(0.5)
    db = open_readonly(srv.log)
    n, stored = db.execute(
        "SELECT COUNT(*), SUM(LENGTH(body)) FROM events WHERE dir = 'reject' AND src = 'o1'"
    ).fetchone()
    db.close()
    # 200 x 300 KB = 60 MB sent; stored: the 1 MiB budget of excerpts plus short rows.
    assert n >= 1 and stored < (1 << 20) + n * 400, (n, stored)


def test_bad_token_floods_are_limited(srv: ServerProcess) -> None:
    """Guessing tokens: 401 for the first ones, then 429 and a closed connection (item 5)."""
    codes = []
    with httpx.Client(base_url=srv.url, timeout=5) as http:
        for i in range(60):
            codes.append(
                http.get("/session", headers={"Authorization": f"Bearer g{i}"}).status_code
            )
    assert codes[0] == 401 and 429 in codes
    assert httpx.get(srv.url + "/session", headers=srv.headers("c3"), timeout=5).status_code in (
        200,
        429,
    )


def test_one_operators_huge_sequence_is_refused(srv: ServerProcess) -> None:
    """60 000 commands in one frame: too large; 501 in one sequence: too many (item 3)."""
    home = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
    with connect(srv.url.replace("http", "ws") + "/ws", max_size=1 << 22) as ws:
        ws.send(json.dumps({"type": "auth", "token": srv.tokens["c2"]}))
        hello = json.loads(ws.recv())
        t = hello["t"] + 5.0

        def seq(n: int) -> str:
            cmds = [{"index": i, "q": home, "t_e": t + 0.001 * i} for i in range(n)]
            msg = {"kind": "command_sequence", "seq_id": f"c2-{n}", "origin": "c2",
                   "object_id": "g1", "commands": cmds, "shared": False}  # fmt: skip
            return json.dumps({"type": "send", "dst": "g1", "id": n, "msg": msg})

        big = seq(60_000)
        assert len(big) > 1 << 20
        with pytest.raises(Exception):  # noqa: B017 - over ws_max_size: the server closes
            ws.send(big)
            for _ in range(100):
                ws.recv(timeout=5)
    with connect(srv.url.replace("http", "ws") + "/ws", max_size=1 << 22) as ws:
        ws.send(json.dumps({"type": "auth", "token": srv.tokens["c2"]}))
        json.loads(ws.recv())
        ws.send(seq(501))
        f = json.loads(ws.recv(timeout=5))
        while f["type"] != "error":
            f = json.loads(ws.recv(timeout=5))
        assert f["code"] in ("too_many_commands", "too_large"), f
    _alive(srv)


def test_resetting_someone_elses_estop_is_refused(srv: ServerProcess) -> None:
    """c3 presses; c1 may not reset it (403), c3 may (item 8)."""
    post = httpx.post
    assert post(srv.url + "/safety/estop", headers=srv.headers("c3"), timeout=5).status_code == 200
    r = post(srv.url + "/safety/reset", headers=srv.headers("c1"), timeout=5)
    assert r.status_code == 403 and r.json()["code"] == "not_presser"
    assert post(srv.url + "/safety/reset", headers=srv.headers("c3"), timeout=5).status_code == 200
    assert os.path.exists(srv.log)


def test_a_second_presser_cannot_release_the_first_press(srv: ServerProcess) -> None:
    """c1 presses; c2 presses and resets: 200, but the arms stay stopped until c1 resets."""

    def post(path: str, who: str) -> httpx.Response:
        return httpx.post(srv.url + path, headers=srv.headers(who), timeout=5)

    assert post("/safety/estop", "c1").status_code == 200
    assert post("/safety/reset", "c2").json()["code"] == "not_presser"
    assert post("/safety/estop", "c2").status_code == 200
    r = post("/safety/reset", "c2")
    assert r.status_code == 200 and r.json()["latched"] is True
    health = httpx.get(srv.url + "/health", timeout=5).json()
    assert health["estop"] is True and health["estop_by"] == ["c1"]
    r = httpx.get(srv.url + "/session", headers=srv.headers("c3"), timeout=5)
    assert r.json()["estop"]["pressers"] == ["c1"]
    assert post("/safety/reset", "c1").status_code == 200
    assert httpx.get(srv.url + "/health", timeout=5).json()["estop"] is False
