"""A scripted console over the network: a :class:`ConsoleAgent` in a client process.

Theory of operation
-------------------
The client fetches the scenario from the server (``GET /session/scenario``), builds
the same :class:`~console.agent.ConsoleAgent` the virtual-time runner builds (same
behaviours, seeds and settings), opens the console's WebSocket, authenticates
with its first frame, and estimates the server's clock with NTP-style ``sync``
exchanges (:class:`~mmteleop.timesync.OffsetEstimator`, minimum-delay filter), so
its ``now`` is the common time base. Then it only moves messages: every
``deliver`` frame goes to ``agent.handle(msg, src, now)``, the agent's timer runs
at ``agent.next_timer()``, and whatever the agent returns is sent as ``send``
frames (with ids, so the server acknowledges each after logging it).

If the connection drops the client reconnects with the same token; the server
then sends the current group table again and the agent re-requests permission.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import httpx
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from console.agent import ConsoleAgent, ConsoleConfig
from console.behaviours import make_behaviour
from mmteleop.errors import MMTeleopError
from mmteleop.messages import BaseMessage, CommandSequence, decode, encode
from mmteleop.timesync import OffsetEstimator
from robot_model.model import load_arm
from scenarios.config import Scenario, parse_scenario
from server.delays import make_estimator
from server.live.frames import kind_of


class ClientError(MMTeleopError):
    """The server refused the client (bad token, unknown console) or cannot be reached."""


@dataclass
class ClientStats:
    """What one scripted console did."""

    sent: Counter[str] = field(default_factory=Counter)  # frames sent, by message kind
    setpoints_sent: int = 0  # commands inside the command sequences sent
    received: Counter[str] = field(default_factory=Counter)
    acked: int = 0
    errors: list[dict[str, Any]] = field(default_factory=list)
    notices: list[dict[str, Any]] = field(default_factory=list)
    connects: int = 0
    offset_s: float | None = None
    sync_error_s: float | None = None


def build_agent(sc: Scenario, console_id: str, behaviour: str | None = None) -> ConsoleAgent:
    """The console agent of ``console_id``, built as :class:`scenarios.runner.VirtualRun` does."""
    if console_id not in sc.console_ids:
        raise ClientError(f"unknown console {console_id!r}; consoles: {sc.console_ids}")
    m = sc.method
    c = sc.console(console_id)
    plant_cfgs = {o.id: sc.plant_config(o.id) for o in sc.objects}
    policy = str(m.estimator)
    estimator = make_estimator(policy, m.window_s if policy != "running_max" else None)
    arm = load_arm(plant_cfgs[sc.object_ids[0]].arm)
    name = behaviour or str(c.behaviour)
    params = c.behaviour_params if behaviour in (None, str(c.behaviour)) else {}
    beh = make_behaviour(name, arm, seed=sc.behaviour_seed(c.id), params=params,
                         horizon_s=sc.duration_s + 60)  # fmt: skip
    cfg = ConsoleConfig(
        uses_method=c.uses_method, k_p=None if m.k_p == "auto" else float(m.k_p),
        command_period_s=m.command_period_s, chunk_s=m.chunk_s,
        primary_processing_s=m.primary_processing_s, probe_period_s=m.probe_period_s,
        share_route="node" if str(m.share_route) == "node" else "direct",
    )  # fmt: skip
    starts = sorted(t for st in sc.subtasks for t in st.starts)
    return ConsoleAgent(c.id, sc.console_ids, plant_cfgs, beh, config=cfg,
                        weights={k.id: k.weight for k in sc.consoles}, sequence_starts=starts,
                        estimator=estimator)  # fmt: skip


def ws_url(http_url: str) -> str:
    """``http://h:p`` -> ``ws://h:p/ws``."""
    base = http_url.rstrip("/")
    if base.startswith("https://"):
        return "wss://" + base[len("https://") :] + "/ws"
    if base.startswith("http://"):
        return "ws://" + base[len("http://") :] + "/ws"
    raise ClientError(f"server URL must start with http:// or https://, got {http_url!r}")


class ScriptedClient:
    """One scripted operator console talking to a live server.

    Args:
        url: the server, ``http://127.0.0.1:8000``.
        console_id: the console this client plays.
        token: its operator token.
        behaviour: behaviour name (default: the scenario's for this console).
        duration_s: stop at this session time [s] (default: the scenario's end).
    """

    def __init__(self, url: str, console_id: str, token: str, *, behaviour: str | None = None,
                 duration_s: float | None = None) -> None:  # fmt: skip
        self.url = url.rstrip("/")
        self.console_id = console_id
        self.token = token
        self.behaviour = behaviour
        self.duration_s = duration_s
        self.stats = ClientStats()
        self.agent: ConsoleAgent | None = None
        self.scenario: Scenario | None = None
        self._offset = OffsetEstimator(window=16)
        self._last_now = -1e18
        self._next_id = 0
        self._ws: ClientConnection | None = None
        self._pending_sync: asyncio.Future[tuple[float, float, float, float]] | None = None
        self._stop = asyncio.Event()

    # -- time ---------------------------------------------------------------------------
    def now(self) -> float:
        """Estimated session time [s]; never goes backwards."""
        if not self._offset.ready:
            raise ClientError("the server's clock is not known yet (no time-sync exchange)")
        self._last_now = max(self._last_now, self._offset.to_remote(time.monotonic()))
        return self._last_now

    async def _sync(self, ws: ClientConnection, n: int = 8) -> None:
        loop = asyncio.get_running_loop()
        for _ in range(n):
            self._pending_sync = loop.create_future()
            await ws.send(json.dumps({"type": "sync", "t1": time.monotonic()}))
            t1, t2, t3, t4 = await asyncio.wait_for(self._pending_sync, 5.0)
            est = self._offset.add_stamps(t1, t2, t3, t4)
        self.stats.offset_s = est.offset_s
        self.stats.sync_error_s = est.error_bound_s

    # -- sending ----------------------------------------------------------------------------
    async def send(self, dst: str, msg: BaseMessage) -> None:
        """Send one message to party ``dst`` (asks for an ack)."""
        if self._ws is None:
            return
        self._next_id += 1
        kind = kind_of(msg)
        text = f'{{"type":"send","dst":{json.dumps(dst)},"id":{self._next_id},"msg":{encode(msg)}}}'
        try:
            await self._ws.send(text)
        except ConnectionClosed:
            return
        self.stats.sent[kind] += 1
        if isinstance(msg, CommandSequence):
            self.stats.setpoints_sent += len(msg.commands)

    async def _send_all(self, outs: list[tuple[str, BaseMessage]]) -> None:
        for dst, msg in outs:
            await self.send(dst, msg)

    # -- running --------------------------------------------------------------------------------
    async def fetch_scenario(self) -> Scenario:
        headers = {"Authorization": f"Bearer {self.token}"}
        async with httpx.AsyncClient(base_url=self.url, headers=headers, timeout=10.0) as http:
            try:
                who = await http.get("/auth/whoami")
            except httpx.HTTPError as err:
                raise ClientError(f"cannot reach {self.url}: {err}") from None
            if who.status_code != 200:
                raise ClientError(f"{self.url} refused the token: {who.status_code} {who.text}")
            if who.json().get("console_id") != self.console_id:
                raise ClientError(f"the token is for {who.json().get('name')!r}, "
                                  f"not {self.console_id!r}")  # fmt: skip
            data = (await http.get("/session/scenario")).json()
        return parse_scenario(data, source=f"{self.url}/session/scenario")

    async def run(self) -> ClientStats:
        """Play the console until ``duration_s`` (or the scenario's end) or :meth:`stop`."""
        self.scenario = sc = await self.fetch_scenario()
        self.agent = build_agent(sc, self.console_id, self.behaviour)
        end = self.duration_s if self.duration_s is not None else sc.duration_s
        while not self._stop.is_set():
            with contextlib.suppress(OSError, ConnectionClosed, TimeoutError):
                await self._session(end)
            if self._stop.is_set() or (self._offset.ready and self.now() >= end):
                break
            await asyncio.sleep(0.5)  # reconnect with the same token
        return self.stats

    def stop(self) -> None:
        """Ask :meth:`run` to end (the socket is closed cleanly)."""
        self._stop.set()

    async def _session(self, end: float) -> None:
        async with connect(ws_url(self.url), max_size=1 << 22) as ws:
            await ws.send(json.dumps({"type": "auth", "token": self.token}))
            hello = json.loads(await asyncio.wait_for(ws.recv(), 10.0))
            if hello.get("type") != "welcome":
                self._stop.set()
                raise ClientError(f"server refused the connection: {hello}")
            self.stats.connects += 1
            self._ws = ws
            reader = asyncio.create_task(self._reader(ws))
            try:
                await self._sync(ws)
                await self._timer_loop(end)
            finally:
                self._ws = None
                reader.cancel()
                with contextlib.suppress(asyncio.CancelledError, ConnectionClosed):
                    await reader

    async def _timer_loop(self, end: float) -> None:
        agent = self.agent
        assert agent is not None
        while not self._stop.is_set():
            now = self.now()
            if now >= end:
                self._stop.set()
                return
            due = agent.next_timer()
            if due <= now:
                await self._send_all(agent.on_timer(now))
                continue
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stop.wait(), min(due - now, end - now))
            if self._ws is None:
                return

    async def _reader(self, ws: ClientConnection) -> None:
        agent = self.agent
        assert agent is not None
        async for raw in ws:
            frame = json.loads(raw)
            kind = frame.get("type")
            if kind == "deliver":
                msg = decode(json.dumps(frame["msg"]))
                self.stats.received[kind_of(msg)] += 1
                if not self._offset.ready:
                    continue
                await self._send_all(agent.handle(msg, frame["src"], self.now()))
            elif kind == "ack":
                self.stats.acked += 1
            elif kind == "sync_reply":
                t4 = time.monotonic()
                fut = self._pending_sync
                if fut is not None and not fut.done():
                    fut.set_result((frame["t1"], frame["t2"], frame["t3"], t4))
            elif kind == "error":
                self.stats.errors.append(frame)
            elif kind == "notice":
                self.stats.notices.append(frame)
        self._ws = None
