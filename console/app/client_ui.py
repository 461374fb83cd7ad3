"""The network side of an operator console: the scripted client with a human agent.

:class:`OperatorClient` *is* :class:`mmteleop.console.app.client.ScriptedClient` (same
WebSocket session, authentication, NTP-style time sync, reconnects, acks); only
the agent differs: a :class:`~mmteleop.console.operators.operator.HumanAgent` configured exactly as
the scripted one (:func:`mmteleop.scenarios.schema.agents.agent_kwargs`). GUI actions arrive from
viser's worker threads and run on the client's event loop through
:meth:`OperatorClient.act`, so the agent is only ever touched by one thread.

With ``scripted=True`` the console is watched, not operated (``mmteleop up
--scripted``): its agent runs the scenario's scripted behaviour for it
(:func:`mmteleop.scenarios.schema.agents.scripted_intent`), as ``mmteleop scripted`` would, while
the page shows it.

Safety and supervision use the REST API with the operator's token: e-stop and
reset (``/safety``), and registering the console's URL for the overview page.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import httpx

from mmteleop.console.app.client import (
    RETRYABLE,
    STATS_KEEP,
    Backoff,
    ClientError,
    ScriptedClient,
)
from mmteleop.console.operators.operator import HumanAgent
from mmteleop.errors import MMTeleopError
from mmteleop.messages import decode
from mmteleop.parties import NODE_ID, Outgoing
from mmteleop.scenarios.schema.agents import agent_kwargs, scripted_intent
from mmteleop.scenarios.schema.config import Scenario
from mmteleop.tls import Trust

Action = Callable[[HumanAgent, float], list[Outgoing] | None]


def human_agent(scenario: Scenario, console_id: str, *, scripted: bool = False) -> HumanAgent:
    """The console's agent as :func:`mmteleop.scenarios.schema.agents.build_agent` configures it,
    with the GUI as its operator (``scripted``: the scenario's behaviour, watched in the GUI)."""
    script = scripted_intent(scenario, console_id) if scripted else None
    return HumanAgent(**agent_kwargs(scenario, console_id), script=script)


class OperatorClient(ScriptedClient):
    """A console played by a person (see module doc); runs until :meth:`stop`."""

    def __init__(self, url: str, console_id: str, token: str, *, scripted: bool = False,
                 trust: Trust | None = None) -> None:  # fmt: skip
        super().__init__(url, console_id, token, duration_s=math.inf, trust=trust)
        self.scripted = scripted
        self.ready = asyncio.Event()
        self.loop: asyncio.AbstractEventLoop | None = None
        self.actions_sent: deque[str] = deque(maxlen=STATS_KEEP)  # kinds sent by GUI actions
        self.failure: BaseException | None = None

    @property
    def human(self) -> HumanAgent | None:
        """The agent, once the scenario is known."""
        return self.agent if isinstance(self.agent, HumanAgent) else None

    async def run(self) -> Any:
        """Fetch the scenario, build the human agent, keep the session up until stopped."""
        self.loop = asyncio.get_running_loop()
        try:
            self.scenario = sc = await self.fetch_scenario()
            self.agent = human_agent(sc, self.console_id, scripted=self.scripted)
        except BaseException as err:
            self.failure = err
            self.ready.set()
            raise
        self.ready.set()
        backoff = Backoff()
        while not self._stop.is_set():  # reconnect with the same token, as the scripted client
            t_start = time.monotonic()
            with contextlib.suppress(*RETRYABLE):
                await self._session(math.inf)
            if self._stop.is_set() or await self.wait_to_reconnect(
                backoff, time.monotonic() - t_start
            ):
                break
        return self.stats

    async def _timer_loop(self, end: float) -> None:
        # Deliveries that arrive before the clock is synchronised are dropped by the
        # scripted client, the group table sent at connect among them: fetch it.
        agent = self.human
        if agent is not None and agent.table is None:
            with contextlib.suppress(httpx.HTTPError, MMTeleopError, ValueError, KeyError):
                await self._fetch_table(agent)
        await super()._timer_loop(end)

    async def _fetch_table(self, agent: HumanAgent) -> None:
        headers = {"Authorization": f"Bearer {self.token}"}
        async with self.http(headers, timeout=5.0) as http:
            data = (await http.get("/session/groups")).json()
        if data.get("groups") and agent.table is None:
            table = decode(json.dumps(data["groups"]))
            await self._send_all(agent.handle(table, NODE_ID, self.now()))

    @property
    def scripted_behaviour(self) -> str | None:
        """The behaviour driving a scripted console (None: a person operates it)."""
        if not self.scripted or self.scenario is None:
            return None
        return str(self.scenario.console(self.console_id).behaviour)

    @property
    def connected(self) -> bool:
        return self._ws is not None and self._offset.ready

    # -- GUI actions (any thread) -----------------------------------------------------
    def act(self, action: Action) -> None:
        """Run ``action(agent, now)`` on the client's loop and send what it returns."""
        loop = self.loop
        if loop is None or loop.is_closed():
            return
        loop.call_soon_threadsafe(lambda: loop.create_task(self._act(action)))

    async def _act(self, action: Action) -> None:
        agent = self.human
        if agent is None or not self._offset.ready:
            return
        outs = action(agent, self.now())
        if not isinstance(outs, list):
            return
        for dst, msg in outs:
            self.actions_sent.append(str(getattr(msg, "kind", type(msg).__name__)))
            await self.send(dst, msg)

    # -- REST (safety, overview) -----------------------------------------------------------
    async def post(self, path: str, body: dict[str, Any] | None = None) -> dict[str, Any]:
        """POST to the server with the operator token; the JSON answer (or the error)."""
        headers = {"Authorization": f"Bearer {self.token}"}
        try:
            async with self.http(headers, timeout=5.0) as http:
                r = await http.post(path, json=body or {})
        except httpx.HTTPError as err:
            raise ClientError(f"{self.url}{path}: {err}") from None
        data: dict[str, Any] = r.json() if r.content else {}
        if r.status_code >= 400:
            data.setdefault("detail", r.text)
            data["status"] = r.status_code
        return data

    async def health(self) -> dict[str, Any] | None:
        """``GET /health`` (with the token: charged to it, not to the token-less pool of
        the address), or None if the server does not answer."""
        headers = {"Authorization": f"Bearer {self.token}"}
        try:
            async with self.http(headers, timeout=2.0) as http:
                r = await http.get("/health")
            return dict(r.json()) if r.status_code == 200 else None
        except (httpx.HTTPError, ValueError):
            return None
