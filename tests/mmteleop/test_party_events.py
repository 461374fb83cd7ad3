"""The event core of both runtimes (mmteleop/party_events.py)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mmteleop.messages import BaseMessage
from mmteleop.parties import Outgoing
from mmteleop.party_events import PartyEvents, PartyTimer


class Ticker:
    """A party that wants its timer at whatever ``wish`` says."""

    def __init__(self, pid: str, wish: float) -> None:
        self.id, self.wish, self.fired = pid, wish, []

    def handle(self, msg: BaseMessage, src: str, now: float) -> list[Outgoing]:
        return []

    def on_timer(self, now: float) -> list[Outgoing]:
        self.fired.append(now)
        self.wish = math.inf
        return []

    def next_timer(self) -> float:
        return self.wish


def run_timers(ev: PartyEvents[str], t_end: float) -> list[tuple[float, object]]:
    seen: list[tuple[float, object]] = []

    def handler(t_due: float, t: float, item: object) -> None:
        if isinstance(item, PartyTimer):
            if ev.fire(item, t_due):
                seen.append((t, item))
                ev.parties[item.party].on_timer(t)
                ev.arm(item.party)
        else:
            seen.append((t, item))

    ev.run_due(t_end, handler)
    return seen


@given(st.lists(st.floats(min_value=0.0, max_value=1e6, allow_nan=False), max_size=50))
def test_items_run_by_time_then_filing_order(times: list[float]) -> None:
    ev: PartyEvents[int] = PartyEvents({})
    for i, t in enumerate(times):
        ev.schedule(t, i)
    order: list[int] = []
    ev.run_due(math.inf, lambda t_due, t, item: order.append(item))  # type: ignore[arg-type]
    assert order == sorted(range(len(times)), key=lambda i: (times[i], i))


def test_the_clock_follows_the_items_then_moves_to_the_end() -> None:
    ev: PartyEvents[str] = PartyEvents({}, start_s=1.0)
    ev.schedule(2.0, "a")
    ev.schedule(3.0, "b")
    ran = []
    assert ev.run_due(2.5, lambda t_due, t, item: ran.append((t, item))) == 1
    assert ran == [(2.0, "a")] and ev.now == 2.5 and ev.next_time() == 3.0


def test_an_item_filed_late_runs_at_once_and_never_moves_the_clock_back() -> None:
    ev: PartyEvents[str] = PartyEvents({}, start_s=5.0)
    ev.schedule(4.0, "late")
    ran = []
    ev.run_due(5.0, lambda t_due, t, item: ran.append((t_due, t)))
    assert ran == [(4.0, 5.0)] and ev.now == 5.0


def test_a_timer_moved_earlier_leaves_the_old_one_stale() -> None:
    p = Ticker("p", 3.0)
    ev: PartyEvents[str] = PartyEvents({"p": p})
    ev.arm("p")
    p.wish = 1.0
    ev.arm("p")  # earlier: filed again
    p.wish = 2.0
    ev.arm("p")  # later than the one filed: nothing
    run_timers(ev, 10.0)
    assert p.fired == [1.0]  # the item at 3.0 was stale


def test_a_timer_wanted_in_the_past_runs_now() -> None:
    p = Ticker("p", 0.5)
    ev: PartyEvents[str] = PartyEvents({"p": p}, start_s=2.0)
    ev.arm("p")
    run_timers(ev, 2.0)
    assert p.fired == [2.0]


def test_no_timer_for_a_party_that_wants_none() -> None:
    p = Ticker("p", math.inf)
    ev: PartyEvents[str] = PartyEvents({"p": p})
    ev.arm("p")
    assert ev.next_time() == math.inf


def test_a_handler_error_propagates_and_its_item_counts_as_run() -> None:
    ev: PartyEvents[str] = PartyEvents({})
    ev.schedule(1.0, "boom")
    ev.schedule(2.0, "next")

    def handler(t_due: float, t: float, item: object) -> None:
        raise RuntimeError(str(item))

    with pytest.raises(RuntimeError, match="boom"):
        ev.run_due(5.0, handler)
    assert ev.processed == 1 and ev.next_time() == 2.0


def test_the_drivers_hook_hears_every_filed_time() -> None:
    heard: list[float] = []
    ev: PartyEvents[str] = PartyEvents({})
    ev.on_schedule = heard.append
    ev.schedule(3.0, "x")
    ev.schedule(1.0, "y")
    assert heard == [3.0, 1.0]
