"""Virtual time: a clock that only moves forward and a deterministic event queue.

Theory of operation
-------------------
Every protocol object in this project takes the current time as a parameter
``now`` [s, common time base]. In virtual time that ``now`` comes from a
:class:`VirtualClock`, which a :class:`Scheduler` advances event by event:

1. ``schedule(t, item)`` files an item for time ``t`` (never before the clock).
2. ``run_until(t_end, handler)`` pops the earliest event, moves the clock to its
   time, and calls ``handler(now, item)``; the handler may schedule further
   events (directly, or by returning ``(t, item)`` pairs). Events at the same
   time run in the order they were scheduled, so a run is a pure function of its
   inputs. When no event is left at or before ``t_end`` the clock moves to
   ``t_end``.

Rules
-----
- The clock refuses to go backwards (:class:`~mmteleop.errors.ProtocolError`),
  and an event cannot be scheduled before the clock's ``now``.
- Times are finite floats; NaN or infinity is refused, except
  ``run_until(math.inf, ...)``, which runs until the queue is empty and leaves the
  clock at the last event's time.
- A refused call leaves the clock and the queue unchanged. An exception raised
  by a handler propagates; the event it was handling counts as run.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable
from typing import Generic, NamedTuple, TypeVar

from mmteleop.errors import ConfigError, ProtocolError

T = TypeVar("T")

Handler = Callable[[float, T], Iterable[tuple[float, T]] | None]
"""``handler(now, item)``; may return ``(t, item)`` pairs to schedule."""


def _finite_time(t: float, what: str) -> float:
    t = float(t)
    if not math.isfinite(t):
        raise ProtocolError(f"{what} must be a finite time in seconds, got {t!r}")
    return t


class VirtualClock:
    """A clock whose ``now`` [s] only moves when told to, and never backwards.

    Args:
        start_s: initial time [s].
    """

    def __init__(self, start_s: float = 0.0) -> None:
        self._now = _finite_time(start_s, "start_s")

    @property
    def now(self) -> float:
        """Current virtual time [s]."""
        return self._now

    def advance_to(self, t: float) -> None:
        """Move the clock to ``t`` [s]; staying put (``t == now``) is allowed.

        Raises:
            ProtocolError: ``t`` is before ``now`` or not finite.
        """
        t = _finite_time(t, "advance_to time")
        if t < self._now:
            raise ProtocolError(
                f"virtual clock cannot go backwards: now is {self._now!r} s, asked for {t!r} s"
            )
        self._now = t

    def advance_by(self, dt_s: float) -> None:
        """Move the clock forward by ``dt_s`` >= 0 [s]."""
        dt_s = _finite_time(dt_s, "dt_s")
        if dt_s < 0:
            raise ProtocolError(f"virtual clock cannot go backwards: dt_s={dt_s!r} is negative")
        self._now += dt_s

    def __repr__(self) -> str:
        return f"VirtualClock(now={self._now!r})"


class ScheduledEvent(NamedTuple, Generic[T]):
    """One entry of an :class:`EventQueue`; also the handle used to cancel it.

    Immutable (a named tuple: one is made for every event, so it must be cheap).
    """

    time_s: float
    """When the event is due [s]."""
    seq_no: int
    """Insertion number; breaks ties between events due at the same time."""
    item: T
    """What the event carries (a message delivery, a timer tick, ...)."""


class EventQueue(Generic[T]):
    """A heap of ``(time, seq_no, item)``: earliest first, ties in insertion order.

    The queue knows nothing of a clock; :class:`Scheduler` adds one.
    """

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, T]] = []
        self._next_seq = 0
        self._cancelled: set[int] = set()
        self._pending: dict[int, float] = {}  # seq_no -> time [s] of live events

    def __len__(self) -> int:
        """Number of events still pending (cancelled ones excluded)."""
        return len(self._pending)

    def __bool__(self) -> bool:
        return bool(self._pending)

    @property
    def scheduled_count(self) -> int:
        """Number of events ever scheduled on this queue."""
        return self._next_seq

    def schedule(self, t: float, item: T) -> ScheduledEvent[T]:
        """File ``item`` for time ``t`` [s] and return its handle.

        Raises:
            ProtocolError: ``t`` is not finite.
        """
        t = _finite_time(t, "event time")
        seq = self._next_seq
        self._next_seq += 1
        heapq.heappush(self._heap, (t, seq, item))
        self._pending[seq] = t
        return ScheduledEvent(t, seq, item)

    def cancel(self, event: ScheduledEvent[T]) -> None:
        """Withdraw a pending event.

        Raises:
            ProtocolError: the event is not pending here (already run, already
                cancelled, or from another queue).
        """
        if not self._is_pending(event):
            raise ProtocolError(
                f"cannot cancel event seq_no={event.seq_no} at {event.time_s!r} s: "
                "it is not pending in this queue (already run or cancelled)"
            )
        del self._pending[event.seq_no]
        self._cancelled.add(event.seq_no)

    def _is_pending(self, event: ScheduledEvent[T]) -> bool:
        return self._pending.get(event.seq_no) == event.time_s

    def _drop_cancelled_top(self) -> None:
        while self._heap and self._heap[0][1] in self._cancelled:
            _, seq, _ = heapq.heappop(self._heap)
            self._cancelled.discard(seq)

    def next_time(self) -> float | None:
        """Time [s] of the earliest pending event, or ``None`` when empty."""
        self._drop_cancelled_top()
        return self._heap[0][0] if self._heap else None

    def pop(self) -> ScheduledEvent[T]:
        """Remove and return the earliest pending event.

        Raises:
            ProtocolError: the queue is empty.
        """
        self._drop_cancelled_top()
        if not self._heap:
            raise ProtocolError("cannot pop from an empty event queue")
        t, seq, item = heapq.heappop(self._heap)
        del self._pending[seq]
        return ScheduledEvent(t, seq, item)

    def _pop_due_item(self, t_end: float) -> tuple[float, T] | None:
        """Remove and return ``(time, item)`` of the earliest pending event if it is
        due at or before ``t_end`` (the scheduler's hot path: no handle is made)."""
        heap, cancelled = self._heap, self._cancelled
        while heap:
            t, seq, item = heap[0]
            if cancelled and seq in cancelled:
                heapq.heappop(heap)
                cancelled.discard(seq)
                continue
            if t > t_end:
                return None
            heapq.heappop(heap)
            del self._pending[seq]
            return t, item
        return None

    def pop_due(self, t: float) -> list[ScheduledEvent[T]]:
        """Remove and return every pending event due at or before ``t`` [s], in order."""
        t = _finite_time(t, "pop_due time")
        due: list[ScheduledEvent[T]] = []
        while (nxt := self.next_time()) is not None and nxt <= t:
            due.append(self.pop())
        return due


class Scheduler(Generic[T]):
    """An :class:`EventQueue` driving a :class:`VirtualClock`.

    Args:
        clock: the clock to advance; a new one starting at ``start_s`` if omitted.
        start_s: start time [s] of the new clock (ignored when ``clock`` is given).
    """

    def __init__(self, clock: VirtualClock | None = None, start_s: float = 0.0) -> None:
        self.clock = clock if clock is not None else VirtualClock(start_s)
        self.queue: EventQueue[T] = EventQueue()
        self._processed = 0

    @property
    def now(self) -> float:
        """Current virtual time [s]."""
        return self.clock.now

    @property
    def events_processed(self) -> int:
        """Number of events handed to a handler so far (for benchmarks)."""
        return self._processed

    @property
    def pending(self) -> int:
        """Number of events still queued."""
        return len(self.queue)

    def schedule(self, t: float, item: T) -> ScheduledEvent[T]:
        """File ``item`` for time ``t`` [s], which must not be before ``now``.

        Raises:
            ProtocolError: ``t`` is before ``now`` or not finite.
        """
        t = _finite_time(t, "event time")
        if t < self.clock.now:
            raise ProtocolError(
                f"cannot schedule an event at {t!r} s: it is before now ({self.clock.now!r} s)"
            )
        return self.queue.schedule(t, item)

    def schedule_in(self, delay_s: float, item: T) -> ScheduledEvent[T]:
        """File ``item`` for ``now + delay_s`` (``delay_s`` >= 0) [s]."""
        delay_s = _finite_time(delay_s, "delay_s")
        if delay_s < 0:
            raise ProtocolError(f"cannot schedule an event {delay_s!r} s in the past")
        return self.queue.schedule(self.clock.now + delay_s, item)

    def cancel(self, event: ScheduledEvent[T]) -> None:
        """Withdraw a pending event (see :meth:`EventQueue.cancel`)."""
        self.queue.cancel(event)

    def next_time(self) -> float | None:
        """Time [s] of the earliest pending event, or ``None``."""
        return self.queue.next_time()

    def step(self, handler: Handler[T]) -> ScheduledEvent[T] | None:
        """Run the earliest event, if any, and return it (``None`` when empty)."""
        if self.queue.next_time() is None:
            return None
        return self._run_next(handler)

    def _run_next(self, handler: Handler[T]) -> ScheduledEvent[T]:
        """Run the earliest event (the queue is known not to be empty)."""
        event = self.queue.pop()
        self.clock.advance_to(event.time_s)
        self._processed += 1
        follow_ups = handler(event.time_s, event.item)
        if follow_ups is not None:
            for t, item in follow_ups:
                self.schedule(t, item)
        return event

    def run_until(self, t_end: float, handler: Handler[T], max_events: int | None = None) -> int:
        """Run every event due at or before ``t_end`` [s], then move the clock there.

        Args:
            t_end: end time [s]; ``math.inf`` runs until the queue is empty and
                leaves the clock at the last event's time.
            handler: called as ``handler(now, item)`` for each event in order.
            max_events: optional guard against runaway loops of zero-delay events.

        Returns:
            Number of events run by this call.

        Raises:
            ProtocolError: ``t_end`` is before ``now`` or NaN, or more than
                ``max_events`` events were due.
            ConfigError: ``max_events`` is negative.
        """
        t_end = float(t_end)
        if math.isnan(t_end) or t_end == -math.inf:
            raise ProtocolError(f"run_until end time must be a time in seconds, got {t_end!r}")
        if t_end < self.clock.now:
            raise ProtocolError(
                f"cannot run until {t_end!r} s: it is before now ({self.clock.now!r} s)"
            )
        if max_events is not None and max_events < 0:
            raise ConfigError(f"max_events must be >= 0 or None, got {max_events!r}")
        ran = 0
        queue, clock = self.queue, self.clock
        while True:
            if max_events is not None and ran >= max_events:
                nxt = queue.next_time()
                if nxt is not None and nxt <= t_end:
                    raise ProtocolError(
                        f"run_until({t_end!r}) stopped after max_events={max_events} events at "
                        f"{clock.now!r} s with {len(queue)} still due or pending"
                    )
            due = queue._pop_due_item(t_end)
            if due is None:
                break
            t, item = due
            clock.advance_to(t)
            self._processed += 1
            follow_ups = handler(t, item)
            if follow_ups is not None:
                for t_next, next_item in follow_ups:
                    self.schedule(t_next, next_item)
            ran += 1
        if math.isfinite(t_end):
            self.clock.advance_to(t_end)
        return ran
