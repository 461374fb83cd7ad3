"""What one running server holds: settings, scenario, engine, tokens, clock, log."""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from typing import Any

from mmteleop.clock import Clock, is_realtime
from mmteleop.scenarios.schema.config import Scenario
from mmteleop.server.live.auth import LimiterTable, Principal, RateLimiter, TokenStore
from mmteleop.server.live.engine import LiveEngine
from mmteleop.server.live.faults import LagStats
from mmteleop.server.live.gate import Inflight
from mmteleop.server.live.reads import ReadCache
from mmteleop.server.live.sessionlog import SessionLog
from mmteleop.server.live.settings import Settings
from mmteleop.server.live.turns import TurnRule, Turns


class Limits:
    """Every rate limit of a server, keyed by token name or client address."""

    def __init__(self, s: Settings) -> None:
        self.rest = LimiterTable(s.rest_rate_per_s, s.rest_burst)  # by token
        self.ws = LimiterTable(s.ws_rate_per_s, s.ws_burst)  # by token, all its sockets
        self.bytes = LimiterTable(s.ingress_bytes_per_s, s.ingress_bytes_burst)  # by token
        self.auth_fail = LimiterTable(s.auth_fail_per_s, s.auth_fail_burst)  # by address
        self.anon = LimiterTable(s.anon_rate_per_s, s.anon_burst)  # by address
        self.health = LimiterTable(s.health_rate_per_s, s.health_burst)  # by address, token-less
        self.inflight = Inflight(s.max_inflight_per_token)  # by token, token-less ones pooled
        self.reject_bytes: dict[str, int] = {}  # by token: refused bytes stored this run
        self.refused: dict[str, int] = {}  # by code: refusals at the door (not logged each)

    def count(self, code: str) -> None:
        self.refused[code] = self.refused.get(code, 0) + 1


@dataclass
class LiveState:
    """The server's state, created in the app's lifespan (no import-time globals)."""

    settings: Settings
    scenario: Scenario
    clock: Clock
    offset_s: float  # session time = clock.now + offset_s (a resumed session continues)
    log: SessionLog
    engine: LiveEngine
    tokens: TokenStore
    closers: dict[str, Any] = field(default_factory=dict)  # console -> its live Connection
    sockets: dict[str, set[Any]] = field(default_factory=dict)  # token name -> Connections
    limits: Limits = field(init=False)
    reads: ReadCache = field(init=False)  # session documents, rebuilt at a bounded rate
    turns: Turns = field(init=False)  # HTTP work in the gaps between the engine's items
    delivery: LagStats = field(default_factory=LagStats)  # written to a socket - t_due
    driver: asyncio.Task[None] | None = None
    wake: asyncio.Future[None] | None = None
    wake_at: float = math.inf
    stopping: bool = False  # the lifespan is shutting down

    def now(self) -> float:
        """Session time [s]."""
        return self.clock.now + self.offset_s

    def __post_init__(self) -> None:
        self.limits = Limits(self.settings)
        # On a virtual clock (tests, replays) every read is built afresh.
        self.reads = ReadCache(self.settings.read_period_s if is_realtime(self.clock) else 0.0)
        self.turns = Turns(self, TurnRule())

    def limiter(self, p: Principal) -> RateLimiter:
        """The REST rate limiter of principal ``p``."""
        return self.limits.rest[p.name]

    def time_base(self) -> dict[str, Any]:
        """The common time base: session time now, Unix time of t = 0, run, resumed."""
        unix_at = getattr(self.clock, "unix_at", None)
        now = self.now()
        return {
            "t": now,
            "unix_t0": None if unix_at is None else unix_at(self.clock.now) - now,
            "run": self.log.run,
            "resumed": self.log.resumed,
            "t_start": self.engine.t0,
            "unit": "s",
            "description": "session time: seconds since the session started (continues on resume)",
        }
