"""Live server delivery latency with 3, 8, 16 and 32 consoles, against plain websockets.

For each count N it writes a scenario (N consoles sharing one Panda, 20 Hz state
samples to every console, emulated constant links: arm -> console 100 ms), starts
``mmteleop server`` on it, and connects N socket clients (one process, asyncio)
that authenticate, synchronise their clock (NTP-style, minimum round trip) and
time every delivered state sample. Printed per N, measured in this run:

* added latency = delivery - ``t_due`` (the emulated arrival time the server
  stamped), p50 / p99 / max [ms] (target at 32: p99 <= 2 ms, max <= 20 ms): on the
  server side, when the frame was written to the socket (``/health`` ``delivery``,
  its last 10 s), and at the client, when it was received (this includes the
  benchmark's own client process, which shares the machine's two cores);
* emulated-delay error = ``t_due - t_sent`` - configured link delay: max |.| [ms];
* server CPU [% of one core] over the window (utime + stime from /proc);
* the baseline: a plain ``websockets`` server with the same fan-out that sends
  each client a frame of the same size at 20 Hz at scheduled times, timed by the
  same client code (receive time - scheduled time).

Run: ``.venv/bin/python benchmarks/bench_live.py [--seconds 10] [--counts 3 8 16 32]``
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from websockets.asyncio.client import connect
from websockets.asyncio.server import serve
from websockets.exceptions import ConnectionClosed

from mmteleop.server.live.process import ServerProcess

LINK_S = 0.1  # arm -> console, constant


def scenario(n: int, duration_s: float) -> str:
    consoles = "\n".join(
        f'[[consoles]]\nid = "c{i}"\nbehaviour = "waypoints"\nbehaviour_seed = {i}\n'
        for i in range(1, n + 1)
    )
    needs = ", ".join(f'c{i} = ["g1"]' for i in range(1, n + 1))
    return f"""name = "bench_live_{n}"
description = "bench: {n} consoles, one Panda, 20 Hz samples"
seed = 0
duration_s = {duration_s}

[method]
sample_period_s = 0.05

[[objects]]
id = "g1"
arm = "panda"

{consoles}
[links]
default = {{ base_s = {LINK_S} }}
node = {{ base_s = 0.03 }}

[[subtasks]]
t_start = 0.0
t_end = {duration_s}
needs = {{ {needs} }}
primaries = {{ g1 = "c1" }}
"""


class Timing:
    """One client's timings [s]."""

    def __init__(self) -> None:
        self.added: list[float] = []
        self.stamp_err: list[float] = []


async def _sync(ws, n: int = 16) -> float:  # type: ignore[no-untyped-def]
    best = (float("inf"), 0.0)
    for _ in range(n):
        t1 = time.monotonic()
        await ws.send(json.dumps({"type": "sync", "t1": t1}))
        while True:
            f = json.loads(await ws.recv())
            if f.get("type") == "sync_reply":
                break
        t4 = time.monotonic()
        rtt = (t4 - t1) - (f["t3"] - f["t2"])
        offset = ((f["t2"] - t1) + (f["t3"] - t4)) / 2
        best = min(best, (rtt, offset))
    return best[1]


async def live_client(url: str, token: str, start: float, end: float, out: Timing) -> None:
    async with connect(url.replace("http", "ws") + "/ws", max_size=1 << 22) as ws:
        await ws.send(json.dumps({"type": "auth", "token": token}))
        assert json.loads(await ws.recv())["type"] == "welcome"
        offset = await _sync(ws)
        while True:
            raw = await ws.recv()
            t_now = time.monotonic() + offset  # session time on receipt
            f = json.loads(raw)
            if f.get("type") != "deliver" or f["src"] != "g1":
                continue
            if t_now > end:
                return
            if t_now >= start:
                out.added.append(t_now - f["t_due"])
                out.stamp_err.append(f["t_due"] - f["t_sent"] - LINK_S)


def cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


async def run_live(n: int, seconds: float, tmp: Path) -> dict[str, float]:
    path = tmp / f"bench_{n}.toml"
    path.write_text(scenario(n, 3600.0))
    srv = ServerProcess(path, tmp / f"bench_{n}.sqlite")
    try:
        tb = json.loads(
            __import__("httpx").get(srv.url + "/session/time", headers=srv.headers("c1")).text
        )
        start = tb["t"] + 3.0
        end = start + seconds
        timings = [Timing() for _ in range(n)]
        tasks = [asyncio.create_task(live_client(srv.url, srv.tokens[f"c{i + 1}"], start, end,
                                                 timings[i])) for i in range(n)]  # fmt: skip
        await asyncio.sleep(3.0)
        c0, w0 = cpu_s(srv.proc.pid), time.monotonic()
        await asyncio.wait_for(asyncio.gather(*tasks), seconds + 30)
        cpu = (cpu_s(srv.proc.pid) - c0) / (time.monotonic() - w0)
        health = __import__("httpx").get(srv.url + "/health").json()
    finally:
        srv.stop()
    added = np.concatenate([t.added for t in timings]) * 1e3
    err = np.abs(np.concatenate([t.stamp_err for t in timings])) * 1e3
    d = health["delivery"]  # the server's own timing: written to the socket - t_due
    return {"n": n, "samples": len(added), "p50": float(np.percentile(added, 50)),
            "p99": float(np.percentile(added, 99)), "max": float(added.max()),
            "s50": d["p50_s"] * 1e3, "s99": d["p99_s"] * 1e3, "smax": d["max_s"] * 1e3,
            "stamp_err": float(err.max()), "cpu": 100 * cpu}  # fmt: skip


async def run_baseline(n: int, seconds: float, size: int) -> dict[str, float]:
    """A plain websockets server: each client gets a frame of ``size`` bytes at 20 Hz."""
    pad = "x" * max(0, size - 80)
    t0 = time.monotonic()

    written: list[float] = []

    async def handler(ws) -> None:  # type: ignore[no-untyped-def]
        loop = asyncio.get_running_loop()
        k = 0
        with contextlib.suppress(ConnectionClosed):
            while True:
                due = t0 + 0.05 * k
                await asyncio.sleep(max(0.0, due - loop.time()))
                await ws.send(f'{{"type":"deliver","t_due":{due!r},"pad":"{pad}"}}')
                if t0 + 3.0 <= due <= t0 + 3.0 + seconds:
                    written.append(time.monotonic() - due)
                k += 1

    async with serve(handler, "127.0.0.1", 0, max_size=1 << 22) as server:
        port = server.sockets[0].getsockname()[1]
        added: list[list[float]] = [[] for _ in range(n)]

        async def client(i: int) -> None:
            async with connect(f"ws://127.0.0.1:{port}") as ws:
                while True:
                    f = json.loads(await ws.recv())
                    t = time.monotonic()
                    if t > t0 + 3.0 + seconds:
                        return
                    if t >= t0 + 3.0:
                        added[i].append(t - f["t_due"])

        await asyncio.gather(*(client(i) for i in range(n)))
    a = np.concatenate(added) * 1e3
    w = np.asarray(written) * 1e3
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "s50": float(np.percentile(w, 50)),
            "s99": float(np.percentile(w, 99)), "smax": float(w.max())}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)  # = /health's window
    ap.add_argument("--counts", type=int, nargs="+", default=[3, 8, 16, 32])
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for n in args.counts:
            live = asyncio.run(run_live(n, args.seconds, Path(d)))
            base = asyncio.run(run_baseline(n, args.seconds, 1100))
            rows.append((live, base))
            print(f"n={n}: done", file=sys.stderr, flush=True)
    print(f"live server, {args.seconds:g} s per count, 20 Hz samples per console, "
          f"links emulated (arm -> console {LINK_S * 1e3:g} ms); times in ms")  # fmt: skip
    print("added latency, server side (written to the socket - t_due) and at the client "
          "(received - t_due), p50 / p99 / max; plain websockets the same way")  # fmt: skip
    print("consoles | frames | server side        | at the client       | stamp err | CPU   "
          "| plain ws server side | plain ws at client")  # fmt: skip
    for lv, b in rows:
        print(f"{lv['n']:8d} | {lv['samples']:6d} | "
              f"{lv['s50']:4.2f} / {lv['s99']:4.2f} / {lv['smax']:5.2f} | "
              f"{lv['p50']:4.2f} / {lv['p99']:5.2f} / {lv['max']:5.2f} | "
              f"{lv['stamp_err']:.1e} | {lv['cpu']:4.1f}% | "
              f"{b['s50']:4.2f} / {b['s99']:4.2f} / {b['smax']:5.2f} | "
              f"{b['p50']:4.2f} / {b['p99']:5.2f} / {b['max']:5.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
