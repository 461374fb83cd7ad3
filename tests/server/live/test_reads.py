"""Reads off the scheduler's path (issue 25).

The session documents are built at most once per period however many read them,
and a read flood against a real server barely moves the arm scheduler's lag p99
(benchmarks/bench_reads.py measures the ratio; the bound here has a margin for a
loaded machine).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from mmteleop.scenarios.schema.config import resolve_scenario
from mmteleop.server.live.process import ServerProcess
from mmteleop.server.live.readflood import run
from mmteleop.server.live.reads import ReadCache
from mmteleop.server.live.routes import session as session_routes
from mmteleop.server.live.routes.session import READS
from tests.server.live.conftest import Live, auth


def test_a_document_is_built_once_per_period_however_many_read_it() -> None:
    cache = ReadCache(0.25)
    built: list[float] = []

    def build_at(t: float) -> object:
        def build() -> dict[str, float]:
            built.append(t)
            return {"t": t}

        return cache.get("session", t, build)

    docs = [build_at(k * 0.001) for k in range(1000)]  # 1000 reads in 1 s
    assert built == [0.0, 0.25, 0.5, 0.75] and docs[-1] == {"t": 0.75}
    assert cache.get("session", 0.8, lambda: {"t": 0.8}, version=1) == {"t": 0.8}  # new input
    assert ReadCache(0.0).get("x", 1.0, lambda: 1) == 1


@pytest.fixture
def servers(tmp_path: Path) -> Iterator[tuple[ServerProcess, ServerProcess]]:
    env = {"MMTELEOP_OBSERVERS": '["o1"]'}
    s = ServerProcess(resolve_scenario("paper/group4"), tmp_path / "r.sqlite", env=env)
    try:
        d = ServerProcess(resolve_scenario("paper/group4"), tmp_path / "d.sqlite", env=env)
    except BaseException:
        s.stop()
        raise
    try:
        yield s, d
    finally:
        s.stop()
        d.stop()


@pytest.mark.slow
def test_a_read_flood_leaves_the_scheduler_on_time(
    servers: tuple[ServerProcess, ServerProcess],
) -> None:
    """Two cycles of 11 s quiet, 11 s of 8 clients reading /session and /session/delays
    from a decoy server, 11 s of the same clients reading from the measured one.

    Target (the benchmark): flood p99 <= 1.2 x decoy p99. Here: <= 2 x + 5 ms, for a
    machine shared with other work (before the read cache: 326 -> 2 399 ms in the
    issue, 7x).
    """
    quiet, flood, decoy = run(servers[0], cycles=2, phase_s=11.0, threads=8,
                              decoy=servers[1])  # fmt: skip
    assert decoy is not None
    assert flood <= 2.0 * decoy + 0.005, (quiet, decoy, flood)


@pytest.mark.asyncio
async def test_session_reads_are_answered_inside_the_door(
    live: Live, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every cached ``GET /session...`` is answered by :class:`FastReads` with the bytes its
    route would give, without FastAPI's routing (the routes here are made to fail), and
    still behind the gate: no token is 401, and the answer carries CORS headers."""
    live.advance(1.0)
    expected = {path: fn(live.state, live.state.tokens.check("tok-viewer"))
                for path, fn in READS.items()}  # fmt: skip

    async def route_used(*_: object) -> None:
        raise AssertionError("a session read went through FastAPI's route")

    monkeypatch.setattr(session_routes, "_answer", route_used)
    origin = {"Origin": "http://127.0.0.1:8080"}
    for path, body in expected.items():
        r = await live.http.get(path, headers={**auth("viewer"), **origin})
        assert r.status_code == 200, (path, r.text)
        assert r.content == body and r.headers["content-type"] == "application/json"
        assert r.headers["access-control-allow-origin"] == origin["Origin"]
        assert (await live.http.get(path)).status_code == 401


def _cpu_s(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far [s] (from /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.slow
def test_a_cached_read_costs_the_server_no_more_than_health(tmp_path: Path) -> None:
    """Server CPU per answered ``/session/delays`` against per ``/health`` (the cheap
    liveness answer consoles poll), in the same run, blocks interleaved.

    A cached read is a dictionary look-up and a copy of bytes once the caller is checked,
    so it must cost no more than ``/health`` (which FastAPI routes, validates and
    encodes). Before reads were answered in the door (FastAPI's route, dependencies and
    response class on every read) the ratio was 1.3-1.8 (load average 8-17); since,
    0.8-1.0. Bound: 1.1.
    """
    s = ServerProcess(resolve_scenario("paper/group4"), tmp_path / "r.sqlite",
                      env={"MMTELEOP_OBSERVERS": '["o1"]', "MMTELEOP_REST_RATE_PER_S": "10000",
                           "MMTELEOP_REST_BURST": "100000",
                           "MMTELEOP_HEALTH_RATE_PER_S": "10000",
                           "MMTELEOP_HEALTH_BURST": "100000"})  # fmt: skip
    try:
        cost = {"/session/delays": 0.0, "/health": 0.0}
        with httpx.Client(base_url=s.url, headers={"Authorization": f"Bearer {s.tokens['o1']}"},
                          timeout=10) as http:  # fmt: skip
            for _ in range(4):
                for path in cost:
                    c0 = _cpu_s(s.proc.pid)
                    for _ in range(150):
                        assert http.get(path).status_code == 200
                    cost[path] += _cpu_s(s.proc.pid) - c0
    finally:
        s.stop()
    ratio = cost["/session/delays"] / cost["/health"]
    assert ratio <= 1.1, cost
