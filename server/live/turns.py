"""Turns: HTTP work runs in the gaps between the scheduler's items.

The engine's items (deliveries, arm steps, node decisions) and every HTTP request
share one event loop. asyncio runs a timer only once the callbacks ahead of it
have run, so a request that is being parsed, checked and answered when an item
falls due makes that item late by what is left of the request, and a read that
rebuilds a session document (up to a few ms) by that much more
(docs/live_server.md, "Reads off the critical path").

:class:`TurnBook` gives each HTTP request a *turn*: a slot of ``cost_s`` of loop
time that ends at least ``margin_s`` before the engine's next item. A request
that arrives in a gap wide enough runs at once; otherwise it waits, and the
waiting requests get turns one party at a time, round robin (a token's name, or
one pool for every request without a valid token), so one flooding client
delays the others by at most one turn each. When no turn at all was given for
``max_wait_s``, one request runs without a gap: a scheduler with no gaps slows
HTTP down but never stops it, and a flood that fills every gap only lengthens
its own queue.

The book reads no clock: :class:`Turns` is its asyncio glue (one timer for all
waiters). On a virtual clock nothing waits (nothing moves while a request waits).
"""

from __future__ import annotations

import asyncio
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from starlette.types import ASGIApp, Receive, Scope, Send

from mmteleop.clock import is_realtime
from mmteleop.server.live.auth import AuthError
from mmteleop.server.live.gate import bearer

T = TypeVar("T")

ANON_TURNS = "(no valid token)"
"""The turn queue of every request that presents no valid token (not a token name)."""


@dataclass(frozen=True)
class TurnRule:
    """How much loop time a request's turn books, and how long one may wait.

    Attributes:
        cost_s: loop time one request is expected to take [s] (a cached read, a
            refusal or ``/health``: 0.3-0.7 ms of server CPU, docs/live_server.md).
        margin_s: what a turn leaves free before the engine's next item [s].
        max_wait_s: after this long without any turn, one runs without a gap [s].
        tick_s: how soon a queue without a gap is looked at again [s].
    """

    cost_s: float = 0.0015
    margin_s: float = 0.001
    max_wait_s: float = 0.05
    tick_s: float = 0.0005

    def __post_init__(self) -> None:
        for name in ("cost_s", "margin_s", "max_wait_s", "tick_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"TurnRule.{name} must be a finite time > 0 s, got {v!r}")


class TurnBook(Generic[T]):
    """Who may run now: booked turns and round-robin queues (sans-IO).

    Every method takes ``now`` and ``next_due`` (session time [s] of the engine's
    earliest item) and returns what to do; tickets are opaque to the book.
    """

    def __init__(self, rule: TurnRule) -> None:
        self.rule = rule
        self.busy_until = -math.inf  # the end of the last booked turn
        self.last_turn = -math.inf  # when the last turn was given
        self._queued_since = math.inf  # when the queues last stopped being empty
        self._queues: dict[str, deque[tuple[T, float]]] = {}  # party -> (ticket, cost)
        self._order: deque[str] = deque()  # parties with waiters, next to be served first
        self.waiting = 0
        self.forced = 0  # turns given without a gap (after max_wait_s)

    def _fits(self, now: float, next_due: float, cost_s: float) -> bool:
        end = max(now, self.busy_until) + cost_s  # after the turns booked before
        return next_due - end >= self.rule.margin_s

    def _book(self, now: float, cost_s: float) -> None:
        self.busy_until = max(now, self.busy_until) + cost_s
        self.last_turn = now

    def _head_cost(self) -> float:
        return self._queues[self._order[0]][0][1]

    def ask(self, party: str, ticket: T, now: float, next_due: float,
            extra_s: float = 0.0) -> bool:  # fmt: skip
        """True: ``ticket`` runs now (its turn is booked); False: it waits in ``party``'s queue.

        ``extra_s``: loop time the request is known to need beyond ``cost_s`` [s] (a
        session document it will rebuild).
        """
        cost = self.rule.cost_s + max(extra_s, 0.0)
        if not self._order and self._fits(now, next_due, cost):
            self._book(now, cost)
            return True
        if not self._order:
            self._queued_since = now
        q = self._queues.get(party)
        if q is None:
            q = self._queues[party] = deque()
            self._order.append(party)
        q.append((ticket, cost))
        self.waiting += 1
        return False

    def drop(self, ticket: T) -> None:
        """Forget a waiting ``ticket`` (its request ended while it waited)."""
        for party, q in list(self._queues.items()):
            for item in q:
                if item[0] is ticket:
                    q.remove(item)
                    self.waiting -= 1
                    if not q:
                        self._forget(party)
                    return

    def _forget(self, party: str) -> None:
        del self._queues[party]
        self._order.remove(party)

    def _pop(self, now: float) -> T:
        party = self._order[0]
        q = self._queues[party]
        ticket, cost = q.popleft()
        self.waiting -= 1
        self._order.rotate(-1)  # the next party is served next
        if not q:
            self._forget(party)
        self._book(now, cost)
        return ticket

    def grant(self, now: float, next_due: float) -> list[T]:
        """The tickets that run now: as many turns as the gap before ``next_due`` holds,
        or one turn when none was given for ``max_wait_s`` and the last one has ended."""
        out: list[T] = []
        while self._order and self._fits(now, next_due, self._head_cost()):
            out.append(self._pop(now))
        if not out and self._order and now >= self._forced_at():
            self.forced += 1
            out.append(self._pop(now))
        return out

    def _forced_at(self) -> float:
        since = max(self.last_turn, self._queued_since)
        return max(since + self.rule.max_wait_s, self.busy_until)

    def next_check(self, now: float, next_due: float) -> float:
        """When :meth:`grant` may give a turn next (inf: nobody waits)."""
        if not self._order:
            return math.inf
        if self._fits(now, next_due, self._head_cost()):
            return now
        after_item = max(next_due, now) + self.rule.tick_s
        return max(now + self.rule.tick_s, min(after_item, self._forced_at()))


class Turns:
    """The book's asyncio glue: a request awaits :meth:`take`; one timer serves the queues."""

    def __init__(self, state: Any, rule: TurnRule) -> None:
        self.state = state
        self.book: TurnBook[asyncio.Future[None]] = TurnBook(rule)
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at = math.inf

    def party(self, scope: Scope) -> str:
        """Whose queue a request waits in: its valid token's name, else :data:`ANON_TURNS`."""
        for k, v in scope.get("headers", ()):
            if k == b"authorization":
                try:
                    return str(self.state.tokens.check(bearer(v.decode("latin-1"))).name)
                except AuthError:  # an unknown or malformed token: the anonymous queue
                    return ANON_TURNS
        return ANON_TURNS

    async def take(self, party: str, extra_s: float = 0.0) -> None:
        """Return once ``party``'s request may run (at once on a virtual clock)."""
        state = self.state
        if not is_realtime(state.clock):
            return
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        if self.book.ask(party, fut, state.now(), state.engine.next_due(), extra_s):
            return
        self._arm(loop)
        try:
            await fut
        except asyncio.CancelledError:
            self.book.drop(fut)
            raise

    def _arm(self, loop: asyncio.AbstractEventLoop) -> None:
        now = self.state.now()
        at = self.book.next_check(now, self.state.engine.next_due())
        if at >= self._timer_at or not math.isfinite(at):
            return
        if self._timer is not None:
            self._timer.cancel()
        self._timer_at = at
        self._timer = loop.call_later(max(at - now, 0.0), self._serve, loop)

    def _serve(self, loop: asyncio.AbstractEventLoop) -> None:
        self._timer, self._timer_at = None, math.inf
        for fut in self.book.grant(self.state.now(), self.state.engine.next_due()):
            if not fut.done():
                fut.set_result(None)
        self._arm(loop)


ExtraCost = Callable[[Any, Scope], float]
"""Loop time [s] a request is known to need beyond the rule's ``cost_s`` (state, scope)."""


class TurnTaking:
    """ASGI middleware, outermost: every HTTP request takes a turn before any work.

    ``extra`` adds what a request is known to cost beyond the rule's ``cost_s`` (the
    session documents a read would rebuild). WebSockets pass at once: their frames
    are the scheduler's own traffic.
    """

    def __init__(self, app: ASGIApp, extra: ExtraCost | None = None) -> None:
        self.app = app
        self.extra = extra

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            state = getattr(getattr(scope.get("app"), "state", None), "live", None)
            turns = getattr(state, "turns", None)
            if turns is not None:
                extra = self.extra(state, scope) if self.extra is not None else 0.0
                await turns.take(turns.party(scope), extra)
        await self.app(scope, receive, send)
