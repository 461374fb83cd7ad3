"""The command book: what a console expects the arm to run, tick by tick."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mmteleop.console.agent.book import CommandBook, GhostBasis, Held, scan_held
from mmteleop.messages import StateSample
from mmteleop.robot_model.model import load_arm
from mmteleop.robot_model.plant import PlantConfig

PERIOD = 0.05


@cache
def home() -> np.ndarray:
    return np.array(load_arm("panda").home)


def sample(t_m: float) -> StateSample:
    q = home().tolist()
    z = [0.0] * len(q)
    return StateSample(
        object_id="g1", t_m=t_m, q=q, dq=z, q_ref=q, dq_ref=z, q_goal=q, t_ramp_end=t_m, w=z
    )


def book(journal: bool = False) -> CommandBook:
    b = CommandBook("c2", PERIOD, journal=journal)
    b.track("g1", PlantConfig(gravity=False), sample(0.0))
    return b


def plan(n: int, k0: int, offset: float) -> tuple[list[int], np.ndarray]:
    ticks = list(range(k0, k0 + n))
    return ticks, np.tile(home() + offset, (n, 1))


def goal_at(b: CommandBook, tick: int) -> np.ndarray:
    sched = b.predictor("g1").schedule
    hits = [g for t, g in zip(sched.ticks, sched.goals, strict=True) if t == round(tick * 50)]
    assert len(hits) == 1, f"tick {tick}: {len(hits)} setpoints in the predictor"
    return hits[0]


def test_shared_commands_replace_own_ones_at_their_ticks() -> None:
    """A fused command takes the tick of the console's own stand-in, in the predictor."""
    b = book()
    ticks, qs = plan(10, 100, 0.01)
    b.plan("g1", ticks, qs, 1.0, sent=False)
    b.share("g1", ticks[:5], np.tile(home() + 0.02, (5, 1)), 2.0, "c1")
    assert [b.held("g1", k) for k in ticks] == [Held.SHARED] * 5 + [Held.GUESS] * 5
    np.testing.assert_allclose(goal_at(b, 102), home() + 0.02)
    np.testing.assert_allclose(goal_at(b, 107), home() + 0.01)


def test_own_plan_never_displaces_a_known_shared_command() -> None:
    """The arm lets shared intent win a tick; so does the book, whatever came first."""
    b = book()
    ticks, _ = plan(10, 100, 0.0)
    b.share("g1", ticks, np.tile(home() + 0.02, (10, 1)), 1.0, "c1")
    b.plan("g1", ticks, np.tile(home() + 0.01, (10, 1)), 2.0, sent=True)
    assert all(b.held("g1", k) is Held.SHARED for k in ticks)
    np.testing.assert_allclose(goal_at(b, 105), home() + 0.02)
    # The no-sharing shadow still knows the own plan.
    shadow = b.shadow("g1").schedule
    assert len(shadow) == 10 and np.allclose(shadow.goals, home() + 0.01)


def test_a_repeated_shared_tick_is_kept() -> None:
    """A duplicated delivery of shared intent changes nothing."""
    b = book(journal=True)
    ticks, qs = plan(4, 100, 0.02)
    b.share("g1", ticks, qs, 1.0, "c1")
    b.share("g1", ticks, qs + 0.5, 1.5, "c1")
    np.testing.assert_allclose(goal_at(b, 101), home() + 0.02)
    assert b.journal is not None and len(b.journal) == 4


def test_forget_removes_a_refused_tick_everywhere() -> None:
    """A refused setpoint leaves predictor, shadow and the held ticks."""
    b = book()
    ticks, qs = plan(3, 100, 0.01)
    b.plan("g1", ticks, qs, 1.0, sent=True)
    b.forget("g1", [101], 2.0)
    assert b.held("g1", 101) is None and b.held("g1", 100) is Held.OWN
    assert len(b.predictor("g1").schedule) == 2 and len(b.shadow("g1").schedule) == 2


def test_clear_from_keeps_shared_commands_for_an_auxiliary() -> None:
    """An auxiliary losing its permission still expects the primary's commands to run."""
    b = book()
    own, qs = plan(10, 100, 0.01)
    b.plan("g1", own, qs, 1.0, sent=False)
    b.share("g1", own[:4], qs[:4], 1.0, "c1")
    b.clear_from(102 * PERIOD, 2.0, own_only=True)
    assert [b.held("g1", k) for k in own[:6]] == [Held.SHARED] * 4 + [None] * 2
    b.clear_from(101 * PERIOD, 2.0)
    assert b.held("g1", 100) is Held.SHARED and b.held("g1", 101) is None
    assert len(b.predictor("g1").schedule) == 1


def test_basis_says_what_the_ghost_rests_on() -> None:
    """Known commands up to now: KNOWN; past them own stand-ins: OWN_PLAN; else HOLD."""
    b = book()
    ticks, qs = plan(40, 1, 0.01)  # ticks 1..40 = 0.05 .. 2.0 s
    b.plan("g1", ticks, qs, 0.0, sent=False)
    b.share("g1", ticks[:20], qs[:20], 0.0, "c1")  # shared up to 1.0 s
    known = b.basis("g1", 0.5, sole=False)
    assert known.kind is GhostBasis.KNOWN and known.known_until_s == pytest.approx(1.0)
    assert "up to +0.5 s" in known.describe(0.5)
    guess = b.basis("g1", 1.5, sole=False)
    assert guess.kind is GhostBasis.OWN_PLAN and guess.since_s == pytest.approx(1.05)
    assert "own plan only since 1.1 s" in guess.describe(1.5)
    only_shared = book()
    only_shared.share("g1", ticks[:20], qs[:20], 0.0, "c1")
    hold = only_shared.basis("g1", 3.0, sole=False)
    assert hold.kind is GhostBasis.HOLD and "hold assumed" in hold.describe(3.0)
    # The only console that can command: nothing held means nothing runs.
    assert only_shared.basis("g1", 3.0, sole=True).kind is GhostBasis.KNOWN


def test_basis_without_a_measurement_is_none() -> None:
    """No measured state: no ghost."""
    b = CommandBook("c1", PERIOD)
    b.track("g1", PlantConfig(gravity=False), None)
    assert b.basis("g1", 1.0, sole=True).kind is GhostBasis.NONE
    assert b.basis(None, 1.0, sole=True).kind is GhostBasis.NONE


def test_a_refused_own_setpoint_leaves_the_primarys_command_at_its_tick() -> None:
    """The arm refusing this console's own setpoint says nothing about the shared one
    another console sent for the same tick: it stays (and may well run)."""
    b = book()
    ticks, qs = plan(4, 100, 0.01)
    b.plan("g1", ticks, qs, 1.0, sent=True)
    b.share("g1", ticks[:2], qs[:2] + 0.01, 1.5, "c1")
    b.forget("g1", ticks, 2.0)
    assert [b.held("g1", k) for k in ticks] == [Held.SHARED] * 2 + [None] * 2
    np.testing.assert_allclose(goal_at(b, 100), home() + 0.02)


def scan_by_the_rule(
    held: dict[int, Held], k: int, k_end: int, k_now: int, sole: bool
) -> tuple[int | None, int | None, bool]:
    """The basis rule tick by tick, as the docstring of ``scan_held`` states it."""
    last_known = gap = None
    for j in range(k, k_end + 1):
        h = held.get(j)
        if h is Held.GUESS or (h is None and not sole):
            gap = j
            break
        if h is not None:
            last_known = j
    if sole or gap is None or gap > k_now:
        return last_known, None, False
    return last_known, gap, any(held.get(j) is Held.GUESS for j in range(gap, k_now + 1))


@settings(max_examples=400, deadline=None)
@given(
    held=st.dictionaries(st.integers(0, 80), st.sampled_from(list(Held)), max_size=60),
    k=st.integers(0, 60),
    ahead=st.integers(-5, 40),
    back=st.integers(0, 40),
    sole=st.booleans(),
)
def test_scan_held_follows_the_rule_tick_by_tick(
    held: dict[int, Held], k: int, ahead: int, back: int, sole: bool
) -> None:
    """The byte-search scan gives what a tick-by-tick walk of the rule gives, for any
    book: gaps, guesses, empty ticks before, inside and past what is held."""
    k_now = k + back
    k_end = k_now + ahead
    assert scan_held(held, k, k_end, k_now, sole=sole) == scan_by_the_rule(
        held, k, k_end, k_now, sole
    )
