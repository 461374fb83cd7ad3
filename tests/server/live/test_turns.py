"""Turns: HTTP work in the gaps between the scheduler's items (issue 25).

The book alone, with times passed in (sans-IO), then its asyncio glue in a live
app on a real-time clock.
"""

from __future__ import annotations

import asyncio
import math

import pytest

from mmteleop.clock import WallClock
from mmteleop.server.live.turns import TurnBook, TurnRule, Turns

RULE = TurnRule(cost_s=0.002, margin_s=0.001, max_wait_s=0.05, tick_s=0.0005)


def test_a_request_in_a_wide_gap_runs_at_once_and_books_its_turn() -> None:
    book: TurnBook[str] = TurnBook(RULE)
    assert book.ask("o1", "a", now=0.0, next_due=0.010)
    assert book.busy_until == pytest.approx(0.002)
    # a second one fits after the first (ends 0.004, 6 ms before the item)
    assert book.ask("o1", "b", now=0.0001, next_due=0.010)
    assert book.busy_until == pytest.approx(0.004)
    assert book.waiting == 0 and book.next_check(0.0, 0.010) == math.inf


def test_a_request_that_would_run_into_the_next_item_waits_for_the_gap_after_it() -> None:
    """The item is due in 2.5 ms: a 2 ms turn would end 0.5 ms before it, less than
    the margin, so the request waits; once the item has run and the next is 20 ms
    away, it runs."""
    book: TurnBook[str] = TurnBook(RULE)
    assert not book.ask("o1", "a", now=0.0, next_due=0.0025)
    assert book.waiting == 1
    assert book.grant(0.001, 0.0025) == []  # still before the item
    assert book.next_check(0.001, 0.0025) == pytest.approx(0.0025 + RULE.tick_s)
    assert book.grant(0.003, 0.023) == ["a"]  # the item ran; the next is far
    assert book.waiting == 0 and book.forced == 0


def test_waiting_parties_are_served_round_robin() -> None:
    """A flood of one party (o1) delays another (c2) by one turn, not by the flood."""
    book: TurnBook[str] = TurnBook(RULE)
    for k in range(10):
        assert not book.ask("o1", f"o1-{k}", now=0.0, next_due=0.001)
    assert not book.ask("c2", "c2-0", now=0.0, next_due=0.001)
    # a gap of two turns: o1's first, then c2's
    assert book.grant(0.002, 0.002 + 2 * RULE.cost_s + RULE.margin_s) == ["o1-0", "c2-0"]
    assert book.waiting == 9


def test_without_any_gap_one_turn_runs_per_max_wait() -> None:
    """A scheduler with items every 1 ms leaves no gap: HTTP slows down, never stops."""
    book: TurnBook[int] = TurnBook(RULE)
    for k in range(3):
        book.ask("o1", k, now=0.0, next_due=0.001)
    given: list[tuple[float, int]] = []
    t = 0.0
    while t < 0.2:
        given += [(t, k) for k in book.grant(t, t + 0.001)]
        t = max(book.next_check(t, t + 0.001), t + 1e-4)
    assert [k for _, k in given] == [0, 1, 2]
    times = [t for t, _ in given]  # the first waited max_wait_s; each later one as long
    gaps = [b - a for a, b in zip([0.0, *times], times, strict=False)]
    assert all(RULE.max_wait_s - 1e-9 <= g <= RULE.max_wait_s + RULE.tick_s + 1e-4 for g in gaps)
    assert book.forced == 3


def test_a_request_gone_while_waiting_leaves_the_queue() -> None:
    book: TurnBook[str] = TurnBook(RULE)
    book.ask("o1", "a", now=0.0, next_due=0.001)
    book.ask("c2", "b", now=0.0, next_due=0.001)
    book.drop("a")
    assert book.waiting == 1 and book.grant(0.002, 1.0) == ["b"]
    book.drop("zzz")  # unknown: nothing happens
    assert book.next_check(0.002, 1.0) == math.inf


def test_a_rule_refuses_times_that_are_not_positive() -> None:
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="cost_s"):
            TurnRule(cost_s=bad)


class _Engine:
    def __init__(self) -> None:
        self.due = math.inf

    def next_due(self) -> float:
        return self.due


class _State:
    """What :class:`Turns` reads of the server: a real-time clock and the engine's next item."""

    def __init__(self) -> None:
        self.clock = WallClock()
        self.engine = _Engine()

    def now(self) -> float:
        return self.clock.now


@pytest.mark.asyncio
async def test_a_request_before_an_item_runs_only_after_it() -> None:
    """On a real clock: an item 0.5 ms away holds a request back; once the engine's next
    item is far (the item ran), the request runs; a request in a wide gap runs at once."""
    state = _State()
    turns = Turns(state, RULE)
    state.engine.due = state.now() + 0.0005
    order: list[str] = []

    async def request(name: str, party: str) -> None:
        await turns.take(party)
        order.append(name)

    held = asyncio.create_task(request("held", "o1"))
    await asyncio.sleep(0.02)
    assert order == [] and turns.book.waiting == 1  # the item is (still) due first
    state.engine.due = state.now() + 1.0  # it ran; the next one is a second away
    await asyncio.wait_for(held, 1.0)
    await asyncio.wait_for(request("free", "c2"), 0.1)
    assert order == ["held", "free"]


@pytest.mark.asyncio
async def test_a_cancelled_request_leaves_no_waiter_behind() -> None:
    state = _State()
    turns = Turns(state, RULE)
    state.engine.due = state.now() + 0.0005
    task = asyncio.create_task(turns.take("o1"))
    await asyncio.sleep(0.005)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert turns.book.waiting == 0
