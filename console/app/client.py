"""A scripted console over the network: a :class:`ConsoleAgent` in a client process.

Theory of operation
-------------------
The client fetches the scenario from the server (``GET /session/scenario``), builds
the same :class:`~mmteleop.console.agent.agent.ConsoleAgent` the virtual-time runner builds (same
behaviours, seeds and settings), opens the console's WebSocket, authenticates
with its first frame, and estimates the server's clock with NTP-style ``sync``
exchanges (:class:`~mmteleop.timesync.OffsetEstimator`, minimum-delay filter), so
its ``now`` is the common time base. Then it only moves messages: every
``deliver`` frame goes to ``agent.handle(msg, src, now)``, the agent's timer runs
at ``agent.next_timer()``, and whatever the agent returns is sent as ``send``
frames (with ids, so the server acknowledges each after logging it).

If the connection drops (or the server restarts) the client reconnects with the
same token, with exponential backoff and jitter (0.2 s doubling to 5 s, reset
after a session that lasted); it synchronises its clock afresh on every
connection (a restarted server has a new clock), the server sends the current
group table again and the agent re-requests permission. Deliveries that arrive
before the clock is known are kept and handled once it is. A refused token ends
the client (:class:`ClientError`). SIGINT/SIGTERM stop it cleanly
(:func:`mmteleop.cli.serve.run_scripted`).

Before the first connection the client warms up (:func:`warm_up`): it runs the
scenario for a few seconds of virtual time in a worker thread, so every kernel
is compiled and every model loaded before a message arrives; a stall there would
otherwise be measured as link delay and kept by the running-max estimates.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import random
import ssl
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import httpx
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI

from mmteleop.console.agent.agent import ConsoleAgent
from mmteleop.errors import MMTeleopError
from mmteleop.messages import BaseMessage, CommandSequence, decode, encode
from mmteleop.scenarios.schema.agents import build_agent
from mmteleop.scenarios.schema.config import Scenario, parse_scenario
from mmteleop.scenarios.virtual.warmup import warm_up
from mmteleop.timesync import OffsetEstimator
from mmteleop.tls import Trust, tls_failure
from mmteleop.wire import PROTOCOL_VERSION, kind_of, version_mismatch

logger = logging.getLogger("mmteleop.client")


class ClientError(MMTeleopError):
    """The server refused the client (bad token, unknown console) or cannot be reached."""


class Backoff:
    """Reconnect delays: ``initial_s`` doubling to ``max_s``, each with +-``jitter`` [0..1].

    ``rng`` makes it deterministic in tests; nothing here reads a clock.
    """

    def __init__(self, initial_s: float = 0.2, max_s: float = 5.0, jitter: float = 0.25,
                 rng: random.Random | None = None) -> None:  # fmt: skip
        self.initial_s = initial_s
        self.max_s = max_s
        self.jitter = jitter
        self._rng = rng or random.Random()
        self._next = initial_s

    def next(self) -> float:
        """The next delay [s]; the one after is twice as long (up to ``max_s``)."""
        d = self._next
        self._next = min(self.max_s, self._next * 2.0)
        return d * (1.0 + self.jitter * (2.0 * self._rng.random() - 1.0))

    def reset(self) -> None:
        self._next = self.initial_s


RETRYABLE = (OSError, ConnectionClosed, TimeoutError, InvalidHandshake, httpx.TransportError)
"""Connection failures worth retrying (not a refused token)."""
SESSION_LASTED_S = 10.0
"""[s] a session this long resets the reconnect backoff."""
ACK_LINGER_S = 3.0
"""How long a run that reached its end waits for the answers to its last frames [s]."""
STATS_KEEP = 100
"""Errors, notices and reconnect waits kept in :class:`ClientStats`, the latest (all
are counted): a console that runs for days, or a server that sends notices without
end, must not grow the process."""


def _latest() -> deque[Any]:
    return deque(maxlen=STATS_KEEP)


@dataclass
class ClientStats:
    """What one scripted console did."""

    sent: Counter[str] = field(default_factory=Counter)  # frames sent, by message kind
    setpoints_sent: int = 0  # commands inside the command sequences sent
    received: Counter[str] = field(default_factory=Counter)
    acked: int = 0
    errors: deque[dict[str, Any]] = field(default_factory=_latest)  # the latest STATS_KEEP
    error_count: int = 0  # all of them: error frames and deliveries the agent refused
    notices: deque[dict[str, Any]] = field(default_factory=_latest)  # the latest STATS_KEEP
    connects: int = 0
    offset_s: float | None = None  # session time minus this process's monotonic clock [s]
    sync_error_s: float | None = None  # its bound: half the exchange's round trip [s]
    wall_offset_s: float | None = None  # the server's wall clock minus this machine's [s]
    reconnect_waits: deque[float] = field(default_factory=_latest)  # backoff delays [s], latest
    warm_up_s: float | None = None  # time spent compiling and loading before connecting

    def error(self, entry: dict[str, Any]) -> None:
        """One error (a frame of the server's, or a delivery the agent refused): kept
        among the latest, counted always."""
        self.errors.append(entry)
        self.error_count += 1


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
        trust: which certificates an ``https://`` server may present
            (:class:`mmteleop.tls.Trust`; default: ``MMTELEOP_CA_FILE``,
            ``MMTELEOP_PIN_SHA256`` or the system's trust store). A refused
            certificate ends the client with one line (:class:`ClientError`).
    """

    def __init__(self, url: str, console_id: str, token: str, *, behaviour: str | None = None,
                 duration_s: float | None = None, trust: Trust | None = None) -> None:  # fmt: skip
        self.url = url.rstrip("/")
        # https/wss: the system store, a CA file or a pin (mmteleop.tls; default from the env)
        self.ssl = (trust or Trust.of()).for_url(self.url)
        # Given no context, httpx builds one and loads a CA bundle into it for every
        # client it makes: 20-55 ms of this loop per REST call (GET /health once a
        # second), on the loop that stamps this console's messages. One context, built
        # here; for http:// a client context without any CA (no TLS can happen, and if
        # it did it would fail closed).
        self._http_tls = self.ssl or ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        self.clock: Callable[[], float] = time.monotonic  # this machine's clock [s]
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
        # deliveries before the clock is known, with this machine's clock at their arrival
        self._early: list[tuple[float, dict[str, Any]]] = []
        self._wake = asyncio.Event()  # stop() or the connection's end
        self._warmed = False
        self._server_unix_t0: float | None = None  # the server's Unix time of t = 0 [s]

    # -- time ---------------------------------------------------------------------------
    def now(self) -> float:
        """Estimated session time [s]; never goes backwards."""
        if not self._offset.ready:
            raise ClientError("the server's clock is not known yet (no time-sync exchange)")
        self._last_now = max(self._last_now, self._offset.to_remote(self.clock()))
        return self._last_now

    async def _sync(self, ws: ClientConnection, n: int = 8) -> None:
        loop = asyncio.get_running_loop()
        for _ in range(n):
            self._pending_sync = loop.create_future()
            await ws.send(json.dumps({"type": "sync", "t1": self.clock()}))
            t1, t2, t3, t4 = await asyncio.wait_for(self._pending_sync, 5.0)
            est = self._offset.add_stamps(t1, t2, t3, t4)
        self.stats.offset_s = est.offset_s
        self.stats.sync_error_s = est.error_bound_s
        if self._server_unix_t0 is not None:
            # Session time is the server's Unix time less its t = 0: both wall clocks,
            # read at one instant (the bound is the exchange's, above).
            mono, wall = self.clock(), time.time()
            self.stats.wall_offset_s = self._server_unix_t0 + mono + est.offset_s - wall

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
        async with self.http(headers, timeout=10.0) as http:
            try:
                who = await http.get("/auth/whoami")
            except httpx.HTTPError as err:
                self.refuse_tls(err)
                raise ClientError(f"cannot reach {self.url}: {err}") from err
            if who.status_code != 200:
                raise ClientError(f"{self.url} refused the token: {who.status_code} {who.text}")
            if who.json().get("console_id") != self.console_id:
                raise ClientError(f"the token is for {who.json().get('name')!r}, "
                                  f"not {self.console_id!r}")  # fmt: skip
            data = (await http.get("/session/scenario")).json()
        return parse_scenario(data, source=f"{self.url}/session/scenario")

    def http(self, headers: dict[str, str] | None = None,
             timeout: float = 5.0) -> httpx.AsyncClient:  # fmt: skip
        """An HTTP client for the server, with this client's TLS trust."""
        return httpx.AsyncClient(base_url=self.url, headers=headers, timeout=timeout,
                                 verify=self._http_tls)  # fmt: skip

    def refuse_tls(self, err: BaseException) -> None:
        """A TLS failure in ``err``'s chain ends the client: one line, never retried."""
        why = tls_failure(err)
        if why is not None:
            self._stop.set()
            raise ClientError(f"{self.url}: {why}") from None

    async def run(self) -> ClientStats:
        """Play the console until ``duration_s`` (or the scenario's end) or :meth:`stop`."""
        backoff = Backoff()
        while True:  # the server may not be up yet, or restarting
            try:
                self.scenario = sc = await self.fetch_scenario()
                break
            except ClientError as err:
                if not isinstance(err.__cause__, RETRYABLE) or self._stop.is_set():
                    raise
                if await self._pause(backoff.next()):
                    return self.stats
        self.agent = build_agent(sc, self.console_id, self.behaviour)
        end = self.duration_s if self.duration_s is not None else sc.end_s
        await self.warm_up()
        while not self._stop.is_set():
            t_start = time.monotonic()
            self.agent.expect_table_resend()  # the server re-sends the table on connect
            try:
                await self._session(end)
            except RETRYABLE as err:
                logger.info("%s: connection lost (%s: %s)", self.console_id,
                            type(err).__name__, err)  # fmt: skip
            if self._stop.is_set() or (self._offset.ready and self.now() >= end):
                break
            if await self.wait_to_reconnect(backoff, time.monotonic() - t_start):
                break
        return self.stats

    async def wait_to_reconnect(self, backoff: Backoff, session_s: float) -> bool:
        """After a session that lasted ``session_s`` [s]: wait the next backoff delay
        (afresh after a session that lasted); True if stopped meanwhile."""
        if session_s > SESSION_LASTED_S:
            backoff.reset()
        self.stats.reconnect_waits.append(delay := backoff.next())
        return await self._pause(delay)

    async def warm_up(self) -> None:
        """Compile and load everything before the first message (see the module doc)."""
        if self._warmed or self.scenario is None:
            return
        t0 = time.perf_counter()
        await asyncio.to_thread(warm_up, self.scenario)
        self._warmed = True
        self.stats.warm_up_s = time.perf_counter() - t0

    async def _pause(self, delay_s: float) -> bool:
        """Wait ``delay_s`` [s] or until :meth:`stop`; True if stopped."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._stop.wait(), delay_s)
        return self._stop.is_set()

    def stop(self) -> None:
        """Ask :meth:`run` to end (the socket is closed cleanly)."""
        self._stop.set()
        self._wake.set()

    @property
    def stopping(self) -> bool:
        """Whether :meth:`stop` was called."""
        return self._stop.is_set()

    async def _session(self, end: float) -> None:
        await self.warm_up()  # once, before the first connection (subclasses' run() too)
        try:
            ws_cm = connect(ws_url(self.url), max_size=1 << 22, open_timeout=10.0, ssl=self.ssl)
            ws = await ws_cm.__aenter__()
        except OSError as err:  # a TLS refusal is final; anything else is retried
            self.refuse_tls(err)
            raise
        except InvalidHandshake as err:  # a server starting or restarting
            raise ConnectionError(f"{self.url}: websocket handshake failed: {err}") from err
        except InvalidURI as err:
            raise ClientError(f"bad server URL {self.url!r}: {err}") from None
        try:
            auth = {"type": "auth", "token": self.token, "version": PROTOCOL_VERSION}
            await ws.send(json.dumps(auth))
            hello = json.loads(await asyncio.wait_for(ws.recv(), 10.0))
            if hello.get("type") != "welcome":
                self._stop.set()
                if hello.get("type") == "error" and hello.get("detail"):
                    raise ClientError(f"{self.url} refused the connection: {hello['detail']}")
                raise ClientError(f"server refused the connection: {hello}")
            theirs = hello.get("protocol_version", 1)  # a server before the field: 1
            if theirs != PROTOCOL_VERSION:
                self._stop.set()
                raise ClientError(f"{self.url}: {version_mismatch(PROTOCOL_VERSION, theirs)}")
            self.stats.connects += 1
            unix_t0 = (hello.get("time_base") or {}).get("unix_t0")
            self._server_unix_t0 = float(unix_t0) if isinstance(unix_t0, int | float) else None
            # A new connection may be to a restarted server with a new clock: sync afresh.
            self._offset = OffsetEstimator(window=16)
            self._early.clear()
            self._ws = ws
            reader = asyncio.create_task(self._reader(ws))
            try:
                await self._sync(ws)
                early, self._early = self._early, []
                for arrived, frame in early:  # kept while the clock was unknown (the group
                    # table, states): handled at the session time they arrived, so what
                    # waited for the time sync is not measured as that much slower (through
                    # a 0.25 s proxy the eight exchanges took 4 s, and c1's links were
                    # measured at 4.2 s). A peer's probe is not answered: its echo would
                    # say it was sent back on arrival; the peer's next probe measures.
                    if frame["msg"].get("kind") == "delay_probe":
                        continue
                    at = max(self._last_now, self._offset.to_remote(arrived))
                    self._last_now = at
                    await self._on_deliver(frame, at)
                await self._timer_loop(end)
                if self.now() >= end:  # the run's end, not a stop (Ctrl-C waits for nothing)
                    await self._await_acks(ACK_LINGER_S)
            finally:
                self._ws = None
                reader.cancel()
                try:
                    await reader
                except asyncio.CancelledError:
                    task = asyncio.current_task()
                    if task is not None and task.cancelling():
                        raise  # our own cancellation (Ctrl-C): never swallow it
                except ConnectionClosed:
                    pass
        finally:
            await ws_cm.__aexit__(None, None, None)

    def _unanswered(self) -> int:
        """Frames sent that got neither an ack nor an error yet."""
        return sum(self.stats.sent.values()) - self.stats.acked - self.stats.error_count

    async def _await_acks(self, timeout_s: float) -> None:
        """At the end of a run: wait (``timeout_s`` [s] at most) for the answers to what
        was sent last; the server acks a frame once its log row is committed, which on
        a loaded host can take longer than the last frames take to be sent."""
        deadline = time.monotonic() + timeout_s
        while self._ws is not None and self._unanswered() > 0 and time.monotonic() < deadline:
            await asyncio.sleep(0.02)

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
                # Yield even when nothing was sent: the consoles of `up` share this
                # event loop, and a timer due again at once must not starve them.
                await asyncio.sleep(0)
                continue
            self._wake.clear()
            if self._ws is None:
                return
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), min(due - now, end - now))
            if self._ws is None:
                return  # the reader saw the connection end (closed, reset, server gone)

    async def _on_deliver(self, frame: dict[str, Any], at: float | None = None) -> None:
        """Hand one delivery to the agent, at session time ``at`` (default: now)."""
        agent = self.agent
        assert agent is not None
        msg = decode(json.dumps(frame["msg"]))
        try:
            outs = agent.handle(msg, frame["src"], self.now() if at is None else at)
        except MMTeleopError as err:  # one bad message (e.g. stamps across a restart)
            logger.warning("%s: %s from %s refused: %s", self.console_id, kind_of(msg),
                           frame["src"], err)  # fmt: skip
            self.stats.error({"type": "agent", "kind": kind_of(msg), "detail": str(err)})
            return
        await self._send_all(outs)

    async def _reader(self, ws: ClientConnection) -> None:
        try:
            await self._read(ws)
        finally:  # however it ended (closed, reset, cancelled): the session is over
            self._ws = None
            self._wake.set()

    async def _read(self, ws: ClientConnection) -> None:
        async for raw in ws:
            frame = json.loads(raw)
            kind = frame.get("type")
            if kind == "deliver":
                self.stats.received[str(frame["msg"].get("kind"))] += 1
                if not self._offset.ready:
                    if len(self._early) < 1000:
                        self._early.append((self.clock(), frame))
                    continue
                await self._on_deliver(frame)
            elif kind == "ack":
                self.stats.acked += 1
            elif kind == "sync_reply":
                t4 = self.clock()
                fut = self._pending_sync
                if fut is not None and not fut.done():
                    fut.set_result((frame["t1"], frame["t2"], frame["t3"], t4))
            elif kind == "error":
                self.stats.error(frame)
            elif kind == "notice":
                self.stats.notices.append(frame)
