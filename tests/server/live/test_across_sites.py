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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.asyncio.client import connect

from mmteleop import wire
from mmteleop.console.agent.primary import TAU_T_CHANGE_S
from mmteleop.console.app.client import ScriptedClient
from mmteleop.console.rules.roles import assign_roles
from mmteleop.scenarios.report.simulate import simulate
from mmteleop.scenarios.schema.config import load_scenario
from mmteleop.scenarios.scoring.live_score import replay_log
from mmteleop.scenarios.scoring.metrics import RunMetrics, compute_metrics
from mmteleop.server.live.process import ServerProcess, free_port
from mmteleop.server.live.sessionlog import open_readonly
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


# -- Real links against emulated ones, in one test session -------------------------------
# The live test scenario's group (three consoles sharing g1) with the links a real run
# here has: c1 behind the proxy (DELAY_S on each of its paths, to the node, the arm and
# the other consoles, all of which cross the proxy once), the others on loopback
# (LOOPBACK_S: the scale of what the probes measure on a direct socket). c2 is primary
# first, then c1 (the far one). The emulated run and the virtual run use these links;
# the real run has them from the proxy and the sockets, with --no-emulate.
LOOPBACK_S = 0.005
REAL_S = 30.0  # scenario duration [s]
SWITCH_S = 12.0  # c2 primary before, c1 after
# Scored from here: every console has joined (through the proxy c1's HTTP calls, its
# WebSocket and its eight time-sync exchanges take 0.5 s each: c1 joins near 9 s) and
# c1, the new primary, has the estimates its roles need (near 16 s).
SCORE_FROM_S = 18.0


def _real_links_scenario(tmp: Path) -> Path:
    text = SCENARIO.read_text()
    head, _, _ = text.partition("[links]")
    head = head.replace("duration_s = 20.0", f"duration_s = {REAL_S}")
    c1 = {"c1->g1", "g1->c1", "c1<->c2", "c1<->c3"}
    needs = '{ c1 = ["g1"], c2 = ["g1"], c3 = ["g1"] }'
    lines = ["[links]", f"default = {{ base_s = {LOOPBACK_S} }}", "", "[links.pairs]",
             *(f'"{p}" = {{ base_s = {DELAY_S} }}' for p in sorted(c1))]  # fmt: skip
    for t0, t1, primary in ((0.0, SWITCH_S, "c2"), (SWITCH_S, REAL_S, "c1")):
        lines += ["", "[[subtasks]]", f"t_start = {t0}", f"t_end = {t1}", f"needs = {needs}",
                  f'primaries = {{ g1 = "{primary}" }}']  # fmt: skip
    path = tmp / "real_links.toml"
    path.write_text(head + "\n".join(lines) + "\n")
    return path


@dataclass
class RealRun:
    log: Path
    delays: dict[str, Any]
    sync_error_s: dict[str, float]  # each console's offset estimate's error bound [s]


async def _run_session(tmp: Path, scenario: Path, *, real: bool) -> RealRun:
    """A fresh server on 127.0.0.2 and three scripted consoles for the whole scenario:
    ``real``: --no-emulate and c1 through the delaying proxy, own clocks; else emulated."""
    name = "real" if real else "emulated"
    srv = ServerProcess(scenario, tmp / f"{name}.sqlite", *(["--no-emulate"] if real else []),
                        host=HOST, port=free_port(HOST))  # fmt: skip
    proxy = DelayProxy((HOST, srv.port), DELAY_S)
    try:
        await proxy.start()
        urls = {c: srv.url for c in OFFSETS}
        if real:
            urls["c1"] = f"http://127.0.0.1:{proxy.port}"
        clients = [OwnClock(urls[c], c, srv.tokens[c], duration_s=REAL_S - 0.5,
                            offset_s=OFFSETS[c] if real else 0.0)
                   for c in OFFSETS]  # fmt: skip
        stats = await asyncio.wait_for(asyncio.gather(*(c.run() for c in clients)), 150.0)
        for c, st in zip(OFFSETS, stats, strict=True):
            assert st.connects >= 1 and st.acked > 0, (name, c, st)
        async with httpx.AsyncClient() as http:
            delays = (await http.get(srv.url + "/session/delays",
                                     headers=srv.headers("c1"))).json()  # fmt: skip
    finally:
        await proxy.close()
        srv.stop()
    errors = {c: float(st.sync_error_s or 0.0) for c, st in zip(OFFSETS, stats, strict=True)}
    return RealRun(srv.log, delays, errors)


def _rows(log: Path, kind: str, src: str) -> list[tuple[float, dict[str, Any]]]:
    """(log time, message) of every ``kind`` that ``src`` sent (as the node received it)."""
    db = open_readonly(log)
    try:
        rows = db.execute("SELECT t, body FROM events WHERE dir = 'in' AND src = ? AND kind = ? "
                          "ORDER BY id", (src, kind)).fetchall()  # fmt: skip
    finally:
        db.close()
    out = []
    for t, body in rows:
        msg = json.loads(body)
        out.append((float(t), msg.get("msg", msg)))
    return out


def _ghost_mdeg(metrics: RunMetrics) -> dict[str, float]:
    return {cm.console: float(cm.e_abs_mdeg or 0.0) for cm in metrics.consoles}


def _rule(primary: str, row: dict[str, Any]) -> Any:
    """Eqs. 20-22 for the delays in ``primary``'s row, with k_p "auto" (Eq. 22's upper
    bound, as mmteleop.console.agent.primary chooses it)."""
    tau_p, tau_pu = row["to_consoles"], row["to_objects"]["g1"]
    k_auto = 1.0 + max(max(tau_p.values()), 1e-3) / tau_pu
    return assign_roles(primary, [primary, *tau_p], tau_p, tau_pu, k_auto)


# How far a role announcement's tau_T may be from the rule applied to the primary's
# latest reported row: the primary announces a change only above TAU_T_CHANGE_S, and
# its estimates move on between a row and the announcement (rows every 2 s).
TAU_T_TOL_S = TAU_T_CHANGE_S + 0.05
# The proxy runs on this test's event loop, beside the three clients: it hands a chunk
# on after its DELAY_S plus that loop's lag, which the direct paths show as well (their
# measured delay is the loop's lag on a loaded host); at least this much.
PROXY_SLACK_S = 0.05


async def test_real_links_roles_t_e_and_ghost_against_emulated(tmp_path: Path) -> None:
    """Real links (--no-emulate, c1 behind the proxy) against the same links emulated:

    1. the probes measure the proxy's delay on every path of c1 (to the arm and to the
       other consoles), within the offset estimates' error bounds and what a direct
       socket measures in the same run;
    2. each primary's roles and tau_T are what Eqs. 20-22
    (mmteleop.console.rules.roles.assign_roles,
       k_p "auto": Eq. 22's upper bound) give for the delays it measured, and tau_T
       follows the proxy: about 2 x DELAY_S with the far primary c1, DELAY_S with c2;
    3. the primary's commands are stamped t_e = t_send + tau_T (Eq. 23) and reach the
       arm before t_e although they cross the proxy;
    4. the ghost error over live/virtual stays within the ratio the emulated links give
       in this test (twice it: two live runs on a shared host).
    """
    scenario = _real_links_scenario(tmp_path)
    real = await _run_session(tmp_path, scenario, real=True)
    emulated = await _run_session(tmp_path, scenario, real=False)
    assert real.delays["emulation_on"] is False and emulated.delays["emulation_on"] is True

    # 1. measured delays
    rows = {c: _rows(real.log, "delay_row", c)[-1][1] for c in OFFSETS}
    direct = max([rows[c]["to_consoles"][q] for c in ("c2", "c3") for q in ("c2", "c3") if q != c]
                 + [rows[c]["to_objects"]["g1"] for c in ("c2", "c3")])  # fmt: skip
    err = real.sync_error_s
    slack = max(PROXY_SLACK_S, direct)
    far = {"g1": rows["c1"]["to_objects"]["g1"], **rows["c1"]["to_consoles"],
           **{f"{c}->c1": rows[c]["to_consoles"]["c1"] for c in ("c2", "c3")}}  # fmt: skip
    print(f"real links: c1's paths {far}, direct at most {direct:.3f} s, sync errors {err}")
    for path, d in far.items():
        other = path.split("->")[0] if "->" in path else path
        bound = err["c1"] + err.get(other, 0.0)  # both ends' clock estimates (arm: exact)
        assert DELAY_S - bound <= d <= DELAY_S + direct + bound + slack, (path, d, bound)
    for c in ("c2", "c3"):  # a round trip through the proxy: c1's clock error cancels
        trip = far[c] + far[f"{c}->c1"]
        top = 2 * (DELAY_S + direct + err[c] + slack)
        assert 2 * DELAY_S - 2 * err[c] <= trip <= top, (c, trip, top)

    # 2. roles and tau_T from the rule, per primary and window
    for primary, t0, t1, lo in (("c2", 0.0, SWITCH_S, DELAY_S),
                                ("c1", SWITCH_S, REAL_S, 2 * DELAY_S)):  # fmt: skip
        own_rows = _rows(real.log, "delay_row", primary)
        said = [m for _, m in _rows(real.log, "group_roles", primary) if t0 <= m["t_s"] < t1]
        assert said, (primary, "announced no roles in its window")
        for m in said:
            # the primary's estimates when it announced lie between the rows it reported
            # before and after (rows every 2 s): the rule applied to either must agree
            before = [r for _, r in own_rows if r["t_m"] <= m["t_s"]][-1:]
            after = [r for _, r in own_rows if r["t_m"] > m["t_s"]][:1]
            rules = [_rule(primary, r) for r in before + after]
            assert any(m["roles"] == {c: str(x) for c, x in rule.roles.items()}
                       and abs(m["tau_T_s"] - rule.tau_T_s) <= TAU_T_TOL_S
                       for rule in rules), (primary, m, rules)  # fmt: skip
            assert lo <= m["tau_T_s"] < lo + 2 * direct + 0.5, (primary, m)  # scheduling slack

        # 3. t_e from tau_T (Eq. 23): the primary plans its own tick k at t_e - tau_T
        # (it may send it later, when it waits for an auxiliary's part to fuse, or
        # earlier, in a stream planned while tau_T was higher); an
        # auxiliary's lead is longer (tau_T + dt_p + B_q->p, docs/method.md); what the
        # primary sends reaches the arm before t_e although c1's path crosses the proxy.
        def tau_at(t: float, said: list[dict[str, Any]] = said) -> float:
            return [m["tau_T_s"] for m in said if m["t_s"] <= t][-1]

        own: list[tuple[float, float]] = []
        for c in OFFSETS:
            for t_in, m in _rows(real.log, "command_sequence", c):
                first = m["commands"][0]
                if m["origin"] != c or not said[0]["t_s"] <= first["t_s"] < t1 - 1.0:
                    continue
                lead, tau = first["t_e"] - first["t_s"], tau_at(first["t_s"])
                if c == primary:
                    assert first["t_e"] > t_in, (c, "late at the arm", t_in, first)
                    if primary in m["fused_from"]:
                        own.append((lead, tau))
                else:
                    assert lead >= tau - TAU_T_TOL_S, (c, "auxiliary lead", lead, tau)
        if primary == "c1":  # the far primary's scripted operator commands all along
            assert own, (primary, "planned no ticks of its own in its window")
        if own:  # a tick sent without waiting for a part to fuse leads by tau_T
            assert max(lead - tau for lead, tau in own) >= -TAU_T_TOL_S, (primary, own)
        print(f"{primary} primary: tau_T {[round(m['tau_T_s'], 3) for m in said]} s, "
              f"own leads {[round(x, 3) for x, _ in own[:3]]}... s")

    # 4. the ghost: live/virtual of the real links within that of the emulated ones
    sc = load_scenario(scenario)
    v = _ghost_mdeg(compute_metrics(simulate(sc, audit=False).trace, warmup_s=SCORE_FROM_S))
    lr = _ghost_mdeg(replay_log(real.log, sc, warmup_s=SCORE_FROM_S).metrics)
    le = _ghost_mdeg(replay_log(emulated.log, sc, warmup_s=SCORE_FROM_S).metrics)
    print(f"mean |E| [mdeg] virtual {v}, real links {lr}, emulated links {le}")
    # The group's ratio, mean |E| over its consoles: one console's own error swings
    # run to run between its low level and its group's (c1 with real links 0.07-7.4 mdeg,
    # virtual 0.24), so a per-console ratio measures that swing, not the links.
    def group(m: dict[str, float]) -> float:
        return sum(m[c] for c in OFFSETS) / len(OFFSETS)

    assert all(v[c] > 0.0 for c in OFFSETS), v
    assert group(lr) / group(v) <= 2.0 * max(group(le) / group(v), 1.0), (lr, le, v)
