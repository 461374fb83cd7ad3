"""The event core both runtimes share: timed items for a set of protocol parties.

A runtime (virtual time in :mod:`mmteleop.scenarios.virtual.runner`, the live server in
:mod:`mmteleop.server.live.engine`) files items on one queue: deliveries of messages, the
parties' timers and its own events (recording, plant steps). :meth:`run_due` runs
every item due at or before a time, in time order and, at equal times, in the order
they were filed, so a run is a pure function of its inputs. Each item runs at its
own due time (or at the time of the item before it, if it was filed late); the
handler says what it means.

A party's timer is an item at its :meth:`~mmteleop.parties.Party.next_timer`. When
the party's wish moves earlier, a new timer item is filed and the old one goes
stale: :meth:`fire` tells a handler whether a timer item is still the party's wish.
docs/architecture.md, "Two runtimes".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Generic, NamedTuple, TypeVar

from mmteleop.parties import Party
from mmteleop.vtime import EventQueue, VirtualClock

T = TypeVar("T")

TIMER_TOL_S = 1e-9
"""[s] a timer item runs if it is within this of the party's current wish."""


class PartyTimer(NamedTuple):
    """The timer item of one party."""

    party: str


class PartyEvents(Generic[T]):
    """A queue of timed items for ``parties``, with their timers (module docstring).

    Args:
        parties: the parties whose timers are kept, by id (the mapping is read, not
            copied: a runtime may add parties later).
        start_s: the time of the first item [s].
    """

    def __init__(self, parties: Mapping[str, Party], start_s: float = 0.0) -> None:
        self.parties = parties
        self.clock = VirtualClock(start_s)
        self.queue: EventQueue[T | PartyTimer] = EventQueue()
        self.on_schedule: Callable[[float], None] | None = None  # a driver's wake-up
        self.processed = 0
        self._timer_at: dict[str, float] = {}

    @property
    def now(self) -> float:
        """The time of the item being run, or of the last one [s]."""
        return self.clock.now

    def schedule(self, t: float, item: T | PartyTimer) -> None:
        """File ``item`` for time ``t`` [s] (a time already past runs next, late)."""
        self.queue.push(t, item)
        if self.on_schedule is not None:
            self.on_schedule(t)

    def next_time(self) -> float:
        """When the earliest item is due [s] (``inf``: none)."""
        t = self.queue.next_time()
        return math.inf if t is None else t

    def arm(self, pid: str) -> None:
        """File party ``pid``'s timer if it now wants one earlier than the one filed."""
        t = self.parties[pid].next_timer()
        if t is None or not math.isfinite(t):
            return
        now = self.clock.now
        if t < now:
            t = now
        if t < self._timer_at.get(pid, math.inf) - TIMER_TOL_S:
            self._timer_at[pid] = t
            self.schedule(t, PartyTimer(pid))

    def fire(self, timer: PartyTimer, t_due: float) -> bool:
        """Whether ``timer`` (due at ``t_due``) is its party's current wish; if so it
        is used up (the handler runs the party's ``on_timer`` and re-arms it)."""
        if abs(self._timer_at.get(timer.party, math.inf) - t_due) > TIMER_TOL_S:
            return False  # superseded by an earlier wish
        del self._timer_at[timer.party]
        return True

    def run_due(self, t_end: float, handler: Callable[[float, float, T | PartyTimer], None]) -> int:
        """Run every item due at or before ``t_end`` [s] as ``handler(t_due, t, item)``
        (``t``: the time it runs at), then move the clock to ``t_end``; returns how
        many ran. An exception of the handler propagates; its item counts as run."""
        queue, clock = self.queue, self.clock
        n = 0
        while (due := queue.pop_due_item(t_end)) is not None:
            t_due, item = due
            if t_due > clock.now:
                clock.advance_to(t_due)
            n += 1
            self.processed += 1
            handler(t_due, clock.now, item)
        if math.isfinite(t_end) and t_end > clock.now:
            clock.advance_to(t_end)
        return n
