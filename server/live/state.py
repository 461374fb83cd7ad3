"""What one running server holds: settings, scenario, engine, tokens, clock, log."""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from typing import Any

from mmteleop.clock import Clock
from scenarios.config import Scenario
from server.live.auth import Principal, RateLimiter, TokenStore
from server.live.engine import LiveEngine
from server.live.sessionlog import SessionLog
from server.live.settings import Settings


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
    limiters: dict[str, RateLimiter] = field(default_factory=dict)
    driver: asyncio.Task[None] | None = None
    wake: asyncio.Future[None] | None = None
    wake_at: float = math.inf
    stopping: bool = False  # the lifespan is shutting down

    def now(self) -> float:
        """Session time [s]."""
        return self.clock.now + self.offset_s

    def limiter(self, p: Principal) -> RateLimiter:
        """The REST rate limiter of principal ``p``."""
        lim = self.limiters.get(p.name)
        if lim is None:
            s = self.settings
            lim = self.limiters[p.name] = RateLimiter(s.rate_limit_per_s, s.rate_burst)
        return lim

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
