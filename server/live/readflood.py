"""A read flood against a real server and the scheduler's lag with and without it.

For benchmarks/bench_reads.py and tests/server/live/test_reads.py: quiet, decoy and
flood phases; in a flood, clients in a process of their own at the lowest CPU
priority (``nice 19``) read ``/session`` and ``/session/delays`` with the observer
token ``o1`` as fast as they are answered; in a decoy phase the same clients read
from a second server of the same scenario instead, so the machine is as busy as in
a flood (the clients, a server answering them) but no read reaches the measured
server. At the end of each phase the measured server's ``/health`` lag (p99 and
max of the items due in its last 10 s).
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


def flood_process(targets: list[tuple[str, str]], threads: int, which: Any, go: MpEvent,
                  quit_: MpEvent, out: Any) -> None:  # fmt: skip
    """At nice 19: while ``go`` is set, ``threads`` clients flood ``targets[which.value]``
    (url, token); after each flood its answers' statuses go to ``out``; ends when
    ``quit_`` is set."""
    os.nice(19)
    while not quit_.is_set():
        if not go.wait(0.2):
            continue
        url, token = targets[which.value]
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
        out: list[Phase] | None = None, decoy: ServerProcess | None = None
        ) -> tuple[float, float, float | None]:  # fmt: skip
    """Quiet and flood phases (and, with ``decoy``, a decoy phase before each flood: the
    same clients flood the decoy, a second server of the same scenario, so the machine
    is as busy as in a flood but no read reaches ``srv``); returns the median lag p99
    of ``srv`` in each kind of phase [s] (decoy: None without one).
    """
    quiet: list[float] = []
    loud: list[float] = []
    fake: list[float] = []
    ctx = mp.get_context("spawn")
    go, quit_, box = ctx.Event(), ctx.Event(), ctx.Queue()
    which = ctx.Value("i", 0)
    targets = [(srv.url, srv.tokens["o1"])]
    if decoy is not None:
        targets.append((decoy.url, decoy.tokens["o1"]))
    proc = ctx.Process(target=flood_process, args=(targets, threads, which, go, quit_, box))
    proc.start()  # started (and its imports done) before the first phase

    def phase(kind: str, target: int | None, into: list[float]) -> None:
        if target is not None:
            which.value = target
            go.set()
        time.sleep(phase_s)
        s = lag(srv.url)
        codes = Counter[int]()
        if target is not None:
            go.clear()
            codes = Counter[int](box.get(timeout=60))
        into.append(s["p99_s"])
        if out is not None:
            out.append((kind, s["p99_s"], s["max_s"], codes))

    try:
        time.sleep(phase_s)  # warm: the window fills with serving-time items
        for _ in range(cycles):
            phase("quiet", None, quiet)
            if decoy is not None:
                phase("decoy", 1, fake)
            phase("flood", 0, loud)
    finally:
        quit_.set()
        proc.join(30)
    return (statistics.median(quiet), statistics.median(loud),
            statistics.median(fake) if fake else None)  # fmt: skip

