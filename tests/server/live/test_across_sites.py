"""Nothing assumes localhost, and real links without emulation are measured.

One server process binds 127.0.0.2 with ``--no-emulate``. Three scripted consoles
join it, each with a clock of its own (offsets of +1000 s, -37 s and 0 from this
machine's monotonic clock, as consoles on other hosts have); c1 joins through a
TCP proxy made here that holds every chunk for ``DELAY_S`` in each direction (a
real link's latency, nothing emulated by the server). The node's probes must
measure that delay on c1's links, and not on the direct ones.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import Iterator

import httpx
import pytest
from websockets.asyncio.client import connect

from console.client import ScriptedClient
from mmteleop import wire
from server.live.process import ServerProcess, free_port
from tests.server.live.conftest import SCENARIO

pytestmark = pytest.mark.slow

HOST = "127.0.0.2"
DELAY_S = 0.25  # one way, each direction, added by the proxy
OFFSETS = {"c1": 1000.0, "c2": -37.0, "c3": 0.0}  # each console's clock vs this machine's


class DelayProxy:
    """TCP proxy on 127.0.0.1 that delivers every chunk ``delay_s`` after it arrived."""

    def __init__(self, target: tuple[str, int], delay_s: float) -> None:
        self.target = target
        self.delay_s = delay_s
        self.port = 0
        self._server: asyncio.Server | None = None
        self._tasks: set[asyncio.Task[None]] = set()

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._handle, "127.0.0.1", 0)
        self.port = self._server.sockets[0].getsockname()[1]

    async def _pipe(self, r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        q: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

        async def writer() -> None:
            while True:
                due, data = await q.get()
                if not data:
                    break
                await asyncio.sleep(max(0.0, due - time.monotonic()))
                w.write(data)
                await w.drain()
            w.close()

        task = asyncio.create_task(writer())
        try:
            while data := await r.read(65536):
                q.put_nowait((time.monotonic() + self.delay_s, data))
        except ConnectionError:
            pass
        q.put_nowait((0.0, b""))
        with contextlib.suppress(ConnectionError):
            await task

    async def _handle(self, r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        ur, uw = await asyncio.open_connection(*self.target)
        both = asyncio.gather(self._pipe(r, uw), self._pipe(ur, w))
        task = asyncio.ensure_future(both)
        self._tasks.add(task)  # type: ignore[arg-type]
        with contextlib.suppress(Exception):
            await task

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for t in self._tasks:
            t.cancel()


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    tmp = tmp_path_factory.mktemp("sites")
    # The test scenario stretched to 10 minutes: the tests join a running session
    # whenever they start.
    text = SCENARIO.read_text().replace("duration_s = 20.0", "duration_s = 600.0")
    for old, new in (("t_end = 20.0", "t_end = 600.0"), ("t_end = 10.0", "t_end = 590.0"),
                     ("t_start = 10.0", "t_start = 590.0")):  # fmt: skip
        assert old in text
        text = text.replace(old, new)
    (tmp / "sites.toml").write_text(text)
    srv = ServerProcess(tmp / "sites.toml", tmp / "s.sqlite", "--no-emulate", host=HOST,
                        port=free_port(HOST))  # fmt: skip
    try:
        yield srv
    finally:
        srv.stop()


def test_printed_urls_tokens_and_overview_on_another_address(server: ServerProcess) -> None:
    assert server.url.startswith(f"http://{HOST}:")
    assert f"http://{HOST}:{server.port}" in server.stderr.read_text()
    assert set(json.loads(server.token_file.read_text())) >= set(OFFSETS)
    assert httpx.get(server.url + "/").status_code == 200
    assert httpx.get(server.url + "/static/overview.js").status_code == 200


async def test_origin_of_the_servers_own_address(server: ServerProcess) -> None:
    url = server.url.replace("http", "ws") + "/ws"
    hello = {"type": "auth", "token": server.tokens["c1"], "version": wire.PROTOCOL_VERSION}
    async with connect(url, origin=f"http://{HOST}:{server.port}") as ws:  # type: ignore[arg-type]
        await ws.send(json.dumps(hello))
        assert json.loads(await ws.recv())["type"] == "welcome"
    with pytest.raises(Exception, match="403"):  # another page's origin is refused
        async with connect(url, origin="http://evil.example:80"):  # type: ignore[arg-type]
            pass


class OwnClock(ScriptedClient):
    """A scripted console whose machine clock is this one's plus ``offset_s``."""

    def __init__(self, *a: object, offset_s: float, **kw: object) -> None:
        super().__init__(*a, **kw)  # type: ignore[arg-type]
        self.clock = lambda: time.monotonic() + offset_s


async def test_real_delay_is_measured_with_own_clocks(server: ServerProcess) -> None:
    proxy = DelayProxy((HOST, server.port), DELAY_S)
    await proxy.start()
    try:
        t_now = httpx.get(server.url + "/session/time", headers=server.headers("c1")).json()["t"]
        until = float(t_now) + 12.0
        urls = {"c1": f"http://127.0.0.1:{proxy.port}", "c2": server.url, "c3": server.url}
        clients = {c: OwnClock(urls[c], c, server.tokens[c], duration_s=until, offset_s=off)
                   for c, off in OFFSETS.items()}  # fmt: skip
        stats = await asyncio.wait_for(
            asyncio.gather(*(c.run() for c in clients.values())), 120.0
        )
        delays = httpx.get(server.url + "/session/delays", headers=server.headers("c1")).json()
    finally:
        await proxy.close()
    assert delays["emulation_on"] is False
    est = delays["estimated"]
    by = dict(zip(OFFSETS, stats, strict=True))
    for c, st in by.items():
        # Each console found the session clock whatever its own: offset = session - its clock.
        assert st.offset_s is not None and st.sync_error_s is not None
        assert st.connects >= 1 and st.acked > 0, (c, st)
    # The offsets differ by the clocks' differences (within both exchanges' error bounds).
    for c in ("c1", "c2"):
        diff = (by[c].offset_s or 0.0) - (by["c3"].offset_s or 0.0)
        bound = (by[c].sync_error_s or 0.0) + (by["c3"].sync_error_s or 0.0)
        assert abs(diff + OFFSETS[c]) <= bound + 1e-3, (c, diff, bound)
    # The proxy's delay is measured on c1's links to and from the node. Their sum is
    # free of the clock offset's error and cannot be below the proxy's round trip; each
    # alone carries the offset estimate's error (bounded by half a round trip, here
    # 0.25 s, but small on a symmetric path), and the direct consoles' stay far below.
    up, down = est["T'_u"]["c1"], est["T'_d"]["c1"]
    direct = (est["T'_u"]["c3"], est["T'_d"]["c3"])
    print(f"c1 (proxy {DELAY_S} s): T'_u {up:.3f} T'_d {down:.3f} s; "
          f"c3 (direct): T'_u {direct[0]:.3f} T'_d {direct[1]:.3f} s")  # fmt: skip
    assert up + down >= 2 * DELAY_S - 1e-3, (up, down)
    assert up + down < 2 * DELAY_S + 0.5, (up, down)  # host scheduling slack
    for kind in ("T'_u", "T'_d"):
        assert est[kind]["c1"] > 0.75 * DELAY_S, (kind, est[kind])
        assert est[kind]["c3"] < DELAY_S / 2, (kind, est[kind])
