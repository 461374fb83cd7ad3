"""Virtual time: a clock that only moves forward and a deterministic event queue.

Every protocol object in this project takes the current time as a parameter
``now`` [s, common time base]. A :class:`VirtualClock` is a ``now`` that moves only
when told to, never backwards; an :class:`EventQueue` holds timed items, earliest
first and, at equal times, in the order they were filed, so a run driven by it is a
pure function of its inputs. :class:`mmteleop.party_events.PartyEvents` joins the
two for both runtimes. Times are finite floats (NaN or infinity is refused with
:class:`~mmteleop.errors.ProtocolError`); a refused call changes nothing.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable
from typing import Generic, NamedTuple, TypeVar

from mmteleop.errors import ProtocolError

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
        if type(t) is not float or not math.isfinite(t):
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

    def push(self, t: float, item: T) -> None:
        """File ``item`` for time ``t`` [s] without making a handle (the runtimes'
        hot path: an item filed this way cannot be cancelled).

        Raises:
            ProtocolError: ``t`` is not finite.
        """
        if type(t) is not float or not math.isfinite(t):
            t = _finite_time(t, "event time")
        seq = self._next_seq
        self._next_seq = seq + 1
        heapq.heappush(self._heap, (t, seq, item))
        self._pending[seq] = t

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

    def pop_due_item(self, t_end: float) -> tuple[float, T] | None:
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
