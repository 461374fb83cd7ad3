"""Tests of the virtual clock and the discrete-event scheduler."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mmteleop.errors import ConfigError, ProtocolError
from mmteleop.vtime import EventQueue, Scheduler, VirtualClock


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


def test_scheduler_refuses_event_in_the_past() -> None:
    """An event before now is refused and not queued."""
    sched: Scheduler[str] = Scheduler(start_s=10.0)
    with pytest.raises(ProtocolError, match=r"at 9\.0 s: it is before now \(10\.0 s\)"):
        sched.schedule(9.0, "late")
    assert sched.pending == 0


def test_run_until_advances_clock_event_by_event() -> None:
    """The handler sees each event's own time as now."""
    sched: Scheduler[str] = Scheduler()
    sched.schedule(0.5, "a")
    sched.schedule(1.5, "b")
    seen: list[tuple[float, str, float]] = []
    sched.run_until(2.0, lambda now, item: seen.append((now, item, sched.now)))
    assert seen == [(0.5, "a", 0.5), (1.5, "b", 1.5)]


def test_run_until_ends_at_t_end() -> None:
    """After running, the clock is at t_end and later events stay queued."""
    sched: Scheduler[str] = Scheduler()
    sched.schedule(1.0, "a")
    sched.schedule(5.0, "b")
    ran = sched.run_until(3.0, lambda now, item: None)
    assert (ran, sched.now, sched.pending, sched.next_time()) == (1, 3.0, 1, 5.0)


def test_run_until_includes_events_at_t_end() -> None:
    """An event due exactly at t_end runs."""
    sched: Scheduler[str] = Scheduler()
    sched.schedule(3.0, "edge")
    assert sched.run_until(3.0, lambda now, item: None) == 1


def test_handler_may_schedule_follow_ups() -> None:
    """Events scheduled by a handler run in the same call when due."""
    sched: Scheduler[int] = Scheduler()
    sched.schedule(0.0, 0)
    times: list[float] = []

    def tick(now: float, n: int) -> None:
        times.append(now)
        if n < 4:
            sched.schedule(now + 0.25, n + 1)

    sched.run_until(10.0, tick)
    assert times == [0.0, 0.25, 0.5, 0.75, 1.0]


def test_handler_may_return_follow_ups() -> None:
    """(t, item) pairs returned by the handler are scheduled."""
    sched: Scheduler[str] = Scheduler()
    sched.schedule(1.0, "ping")
    seen: list[tuple[float, str]] = []

    def handle(now: float, item: str) -> list[tuple[float, str]]:
        seen.append((now, item))
        return [(now + 2.0, "pong")] if item == "ping" else []

    sched.run_until(5.0, handle)
    assert seen == [(1.0, "ping"), (3.0, "pong")]


def test_run_until_refuses_end_before_now() -> None:
    """run_until with an end before now raises ProtocolError."""
    sched: Scheduler[str] = Scheduler(start_s=2.0)
    with pytest.raises(ProtocolError, match=r"cannot run until 1\.0 s"):
        sched.run_until(1.0, lambda now, item: None)


def test_run_until_infinity_drains_queue() -> None:
    """run_until(inf) runs every event and leaves the clock at the last one."""
    sched: Scheduler[str] = Scheduler()
    sched.schedule(7.0, "a")
    sched.schedule(2.0, "b")
    sched.run_until(math.inf, lambda now, item: None)
    assert (sched.now, sched.pending) == (7.0, 0)


def test_max_events_stops_runaway_loop() -> None:
    """A self-rescheduling zero-delay event hits the max_events guard."""
    sched: Scheduler[str] = Scheduler()
    sched.schedule(0.0, "loop")
    with pytest.raises(ProtocolError, match="max_events=100"):
        sched.run_until(1.0, lambda now, item: [(now, item)], max_events=100)


def test_max_events_must_not_be_negative() -> None:
    """A negative max_events is a ConfigError."""
    with pytest.raises(ConfigError, match="max_events must be >= 0"):
        Scheduler[str]().run_until(1.0, lambda now, item: None, max_events=-1)


def test_events_processed_counts_across_calls() -> None:
    """events_processed counts every handled event."""
    sched: Scheduler[int] = Scheduler()
    for i in range(5):
        sched.schedule(float(i), i)
    sched.run_until(2.0, lambda now, item: None)
    sched.run_until(10.0, lambda now, item: None)
    assert sched.events_processed == 5


def test_step_on_empty_scheduler_returns_none() -> None:
    """step() with nothing queued does nothing."""
    sched: Scheduler[int] = Scheduler(start_s=1.0)
    assert sched.step(lambda now, item: None) is None
    assert sched.now == 1.0


def test_shared_clock_is_advanced() -> None:
    """A scheduler advances the clock it was given."""
    clock = VirtualClock()
    sched: Scheduler[str] = Scheduler(clock)
    sched.schedule(4.0, "x")
    sched.run_until(4.5, lambda now, item: None)
    assert clock.now == 4.5


@given(st.lists(st.floats(min_value=0.0, max_value=1e6, allow_nan=False), max_size=50))
def test_events_run_sorted_by_time_then_insertion(times: list[float]) -> None:
    """Whatever the schedule order, events run by (time, insertion order)."""
    sched: Scheduler[int] = Scheduler()
    for i, t in enumerate(times):
        sched.schedule(t, i)
    order: list[int] = []
    sched.run_until(math.inf, lambda now, item: order.append(item))
    assert order == sorted(range(len(times)), key=lambda i: (times[i], i))
