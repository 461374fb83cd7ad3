"""Reads off the scheduler's path (issue 25).

The session documents are built at most once per period however many read them,
and a read flood against a real server barely moves the arm scheduler's lag p99
(benchmarks/bench_reads.py measures the ratio; the bound here has a margin for a
loaded machine).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from scenarios.config import resolve_scenario
from server.live.process import ServerProcess
from server.live.readflood import run
from server.live.reads import ReadCache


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
def srv(tmp_path: Path) -> Iterator[ServerProcess]:
    s = ServerProcess(resolve_scenario("paper/group4"), tmp_path / "r.sqlite",
                      env={"MMTELEOP_OBSERVERS": '["o1"]'})  # fmt: skip
    try:
        yield s
    finally:
        s.stop()


@pytest.mark.slow
def test_a_read_flood_leaves_the_scheduler_on_time(srv: ServerProcess) -> None:
    """Two cycles of 11 s quiet, 11 s of 8 clients reading /session and /session/delays.

    Target (the benchmark): flood p99 <= 1.2 x quiet p99. Here: <= 2 x + 100 ms, for a
    machine shared with other work (before: 326 -> 2 399 ms in the issue, 7x).
    """
    quiet, flood = run(srv, cycles=2, phase_s=11.0, threads=8)
    assert flood <= 2.0 * quiet + 0.1, (quiet, flood)
