"""Tests of the virtual clock and the discrete-event scheduler."""

from __future__ import annotations

import math

import pytest

from mmteleop.errors import ProtocolError
from mmteleop.vtime import EventQueue, VirtualClock


def test_clock_starts_at_given_time() -> None:
    """A new clock reads its start time."""
    assert VirtualClock(2.5).now == 2.5


def test_clock_advances_forward() -> None:
    """advance_to moves the clock to the given time."""
    clock = VirtualClock()
    clock.advance_to(1.25)
    assert clock.now == 1.25


def test_clock_may_stay_put() -> None:
    """Advancing to the current time is allowed."""
    clock = VirtualClock(3.0)
    clock.advance_to(3.0)
    assert clock.now == 3.0


def test_clock_refuses_to_go_backwards_and_stays() -> None:
    """Going backwards raises ProtocolError and leaves the time unchanged."""
    clock = VirtualClock(5.0)
    with pytest.raises(ProtocolError, match=r"cannot go backwards: now is 5\.0 s, asked for 4\.0"):
        clock.advance_to(4.0)
    assert clock.now == 5.0


def test_clock_refuses_nan() -> None:
    """A NaN time is refused."""
    with pytest.raises(ProtocolError, match="must be a finite time"):
        VirtualClock().advance_to(math.nan)


def test_clock_advance_by_refuses_negative_step() -> None:
    """advance_by refuses a negative step."""
    with pytest.raises(ProtocolError, match=r"dt_s=-0\.1 is negative"):
        VirtualClock().advance_by(-0.1)


def test_queue_pops_in_time_order() -> None:
    """Events come out earliest first."""
    q: EventQueue[str] = EventQueue()
    q.schedule(3.0, "c")
    q.schedule(1.0, "a")
    q.schedule(2.0, "b")
    assert [q.pop().item for _ in range(3)] == ["a", "b", "c"]


def test_queue_breaks_ties_by_insertion_order() -> None:
    """Events at the same time come out in the order they were scheduled."""
    q: EventQueue[int] = EventQueue()
    for i in range(10):
        q.schedule(1.0, i)
    assert [e.item for e in q.pop_due(1.0)] == list(range(10))


def test_pop_due_takes_only_due_events() -> None:
    """pop_due returns events at or before t and leaves later ones."""
    q: EventQueue[str] = EventQueue()
    q.schedule(1.0, "a")
    q.schedule(2.0, "b")
    q.schedule(2.5, "c")
    assert [e.item for e in q.pop_due(2.0)] == ["a", "b"]
    assert q.next_time() == 2.5
    assert len(q) == 1


def test_next_time_of_empty_queue_is_none() -> None:
    """An empty queue has no next time."""
    assert EventQueue[int]().next_time() is None


def test_pop_from_empty_queue_raises() -> None:
    """Popping an empty queue raises ProtocolError."""
    with pytest.raises(ProtocolError, match="empty event queue"):
        EventQueue[int]().pop()


def test_cancelled_event_is_skipped() -> None:
    """A cancelled event is never popped and no longer counted."""
    q: EventQueue[str] = EventQueue()
    handle = q.schedule(1.0, "a")
    q.schedule(2.0, "b")
    q.cancel(handle)
    assert len(q) == 1
    assert q.next_time() == 2.0
    assert [e.item for e in q.pop_due(10.0)] == ["b"]


def test_cancel_twice_raises() -> None:
    """Cancelling an event that is no longer pending raises ProtocolError."""
    q: EventQueue[str] = EventQueue()
    handle = q.schedule(1.0, "a")
    q.cancel(handle)
    with pytest.raises(ProtocolError, match=r"seq_no=0 .* not pending"):
        q.cancel(handle)


def test_schedule_refuses_infinite_time() -> None:
    """An event cannot be scheduled at infinity."""
    with pytest.raises(ProtocolError, match="event time must be a finite time"):
        EventQueue[int]().schedule(math.inf, 1)


def test_push_orders_with_scheduled_items_and_refuses_non_finite_times() -> None:
    """push (no handle) files items like schedule: by time, ties in filing order; a
    NaN or infinite time is refused and files nothing; an int time is a float time."""
    q = EventQueue[str]()
    q.push(2.0, "b")
    q.schedule(1.0, "a")
    q.push(2, "c")
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ProtocolError, match="finite"):
            q.push(bad, "x")
    assert len(q) == 3
    assert [(e.time_s, e.item) for e in q.pop_due(5.0)] == [(1.0, "a"), (2.0, "b"), (2.0, "c")]
    assert isinstance(q.scheduled_count, int) and q.scheduled_count == 3
