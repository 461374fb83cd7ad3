"""A read flood against a real server and the scheduler's lag with and without it.

For benchmarks/bench_reads.py and tests/server/live/test_reads.py: quiet and flood
phases; in a flood, clients in a process of their own at the lowest CPU priority
(``nice 19``) read ``/session`` and ``/session/delays`` with the observer token
``o1`` as fast as they are answered; at the end of each phase ``/health``'s lag
(p99 and max of the items due in its last 10 s).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import statistics
import threading
import time
from collections import Counter
from multiprocessing.synchronize import Event as MpEvent
from typing import Any

import httpx

from mmteleop.server.live.process import ServerProcess

PATHS = ("/session", "/session/delays")


def flood(url: str, token: str, stop: threading.Event, codes: Counter[int]) -> None:
    """Read the session's documents until ``stop``; counts the answers' statuses."""
    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"},
                      timeout=10) as http:  # fmt: skip
        k = 0
        while not stop.is_set():
            try:
                codes[http.get(PATHS[k % len(PATHS)]).status_code] += 1
            except httpx.HTTPError:
                codes[0] += 1
            k += 1


def flood_process(url: str, token: str, threads: int, go: MpEvent, quit_: MpEvent,
                  out: Any) -> None:  # fmt: skip
    """At nice 19: while ``go`` is set, ``threads`` clients flood; after each flood its
    answers' statuses go to ``out``; ends when ``quit_`` is set."""
    os.nice(19)
    while not quit_.is_set():
        if not go.wait(0.2):
            continue
        done, codes = threading.Event(), Counter[int]()
        pool = [threading.Thread(target=flood, args=(url, token, done, codes))
                for _ in range(threads)]  # fmt: skip
        for th in pool:
            th.start()
        while go.is_set() and not quit_.is_set():
            time.sleep(0.05)
        done.set()
        for th in pool:
            th.join()
        out.put(dict(codes))


def lag(url: str) -> dict[str, float]:
    return dict(httpx.get(url + "/health", timeout=10).json()["lag"])


Phase = tuple[str, float, float, Counter[int]]


def run(srv: ServerProcess, cycles: int, phase_s: float, threads: int,
        out: list[Phase] | None = None) -> tuple[float, float]:  # fmt: skip
    """Quiet and flood phases; returns the median lag p99 of each [s]."""
    quiet: list[float] = []
    loud: list[float] = []
    ctx = mp.get_context("spawn")
    go, quit_, box = ctx.Event(), ctx.Event(), ctx.Queue()
    proc = ctx.Process(target=flood_process,
                       args=(srv.url, srv.tokens["o1"], threads, go, quit_, box))  # fmt: skip
    proc.start()  # started (and its imports done) before the first phase
    try:
        time.sleep(phase_s)  # warm: the window fills with serving-time items
        for _ in range(cycles):
            time.sleep(phase_s)
            q = lag(srv.url)
            quiet.append(q["p99_s"])
            if out is not None:
                out.append(("quiet", q["p99_s"], q["max_s"], Counter()))
            go.set()
            time.sleep(phase_s)
            f = lag(srv.url)
            go.clear()
            codes = Counter[int](box.get(timeout=60))
            loud.append(f["p99_s"])
            if out is not None:
                out.append(("flood", f["p99_s"], f["max_s"], codes))
    finally:
        quit_.set()
        proc.join(30)
    return statistics.median(quiet), statistics.median(loud)
