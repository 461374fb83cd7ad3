"""Bandwidth of a live session on the wire: per console, each way, and per arm.

It starts ``mmteleop server`` on a scenario (default: the shipped ``default``) and
runs every console of it as a scripted console (one process, asyncio), each through
its own counting TCP proxy on loopback, so the figures are what crosses a real
network connection: WebSocket frames with their headers, the HTTP of the REST calls
and the handshakes (TCP/IP headers and TLS records are not counted: add ~5 % for
TLS). Messages the console receives are also summed by sender (the node ``S``, each
arm, the other consoles: the message bodies alone), so the share of one arm's
states is visible. Printed per console, over the measured window (after every
console has connected and synchronised its clock):

* up [KiB/s] (console -> server) and down [KiB/s] (server -> console) on the wire;
* down bodies by sender [KiB/s]: ``S``, each object, other consoles;

and the totals: per console (mean, max) and per arm (the bodies from one object to
all consoles).

Run: ``.venv/bin/python benchmarks/bench_bandwidth.py [--scenario default]
[--seconds 60]`` (docs/deployment.md "Bandwidth" quotes its figures).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import httpx

from mmteleop.console.app.client import ScriptedClient
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.server.live.process import ServerProcess


class CountingProxy:
    """TCP proxy on 127.0.0.1 that counts the bytes each way (all its connections)."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self.up = 0  # client -> server [bytes]
        self.down = 0
        self.port = 0
        self._server: asyncio.Server | None = None

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._handle, "127.0.0.1", 0)
        self.port = self._server.sockets[0].getsockname()[1]

    async def _pipe(self, r: asyncio.StreamReader, w: asyncio.StreamWriter, up: bool) -> None:
        with contextlib.suppress(ConnectionError):
            while data := await r.read(65536):
                if up:
                    self.up += len(data)
                else:
                    self.down += len(data)
                w.write(data)
                await w.drain()
        w.close()

    async def _handle(self, r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        ur, uw = await asyncio.open_connection(*self.target)
        await asyncio.gather(self._pipe(r, uw, True), self._pipe(ur, w, False))

    def close(self) -> None:
        if self._server is not None:
            self._server.close()


class CountingClient(ScriptedClient):
    """A scripted console that sums the bodies it receives by sender."""

    def __init__(self, *a: Any, **kw: Any) -> None:
        super().__init__(*a, **kw)
        self.by_src: Counter[str] = Counter()

    async def _on_deliver(self, frame: dict[str, Any]) -> None:
        self.by_src[str(frame["src"])] += len(json.dumps(frame["msg"], separators=(",", ":")))
        await super()._on_deliver(frame)


async def measure(server: ServerProcess, consoles: list[str], seconds: float) -> None:
    proxies = {c: CountingProxy(("127.0.0.1", server.port)) for c in consoles}
    for p in proxies.values():
        await p.start()
    t0 = float(httpx.get(server.url + "/session/time", headers=server.headers(consoles[0]))
               .json()["t"])  # fmt: skip
    end = t0 + 60.0 + seconds  # session time: generous for warm-up and connection
    clients = {c: CountingClient(f"http://127.0.0.1:{proxies[c].port}", c, server.tokens[c],
                                 duration_s=end) for c in consoles}  # fmt: skip
    tasks = [asyncio.create_task(cl.run()) for cl in clients.values()]
    while not all(cl._offset.ready for cl in clients.values()):  # every console joined
        await asyncio.sleep(0.2)
    await asyncio.sleep(2.0)  # past the joins' bursts (group table, grants)
    start = {c: (p.up, p.down, Counter(clients[c].by_src)) for c, p in proxies.items()}
    t_start = time.monotonic()
    await asyncio.sleep(seconds)
    span = time.monotonic() - t_start
    stop = {c: (p.up, p.down, Counter(clients[c].by_src)) for c, p in proxies.items()}
    for cl in clients.values():
        cl.stop()
    await asyncio.gather(*tasks, return_exceptions=True)
    for p in proxies.values():
        p.close()

    kib = 1024.0
    print(f"window {span:.1f} s, {len(consoles)} consoles")
    print("console   up KiB/s  down KiB/s   down bodies by sender [KiB/s]")
    per_arm: Counter[str] = Counter()
    ups, downs = [], []
    for c in consoles:
        up = (stop[c][0] - start[c][0]) / span / kib
        down = (stop[c][1] - start[c][1]) / span / kib
        bodies = stop[c][2] - start[c][2]
        ups.append(up)
        downs.append(down)
        parts = ", ".join(f"{s} {n / span / kib:.2f}" for s, n in sorted(bodies.items()))
        print(f"{c:8s} {up:9.2f} {down:11.2f}   {parts}")
        for s, n in bodies.items():
            if s != "S" and s not in consoles:
                per_arm[s] += n
    print(f"per console: up mean {sum(ups) / len(ups):.2f} max {max(ups):.2f} KiB/s; "
          f"down mean {sum(downs) / len(downs):.2f} max {max(downs):.2f} KiB/s")  # fmt: skip
    for arm, n in sorted(per_arm.items()):
        print(f"per arm {arm}: {n / span / kib:.2f} KiB/s of state and reports to "
              f"{len(consoles)} consoles ({n / span / kib / len(consoles):.2f} per console)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--seconds", type=float, default=60.0)
    args = ap.parse_args()
    path = resolve_scenario(args.scenario)
    sc = load_scenario(path)
    with tempfile.TemporaryDirectory() as tmp:
        server = ServerProcess(path, Path(tmp) / "bw.sqlite")
        try:
            asyncio.run(measure(server, list(sc.console_ids), args.seconds))
        finally:
            server.stop()


if __name__ == "__main__":
    main()
