"""The e-stop latch's rules (one press per presser; a reset clears only one's own)."""

from __future__ import annotations

import pytest

from mmteleop.server.live.estop import EstopLatch, NothingLatched, ResetRefused


def test_each_press_latches_on_its_own() -> None:
    """Two pressers: two standing presses, the first presser first."""
    latch = EstopLatch()
    latch.press("c1", 1.0, "hand in cell")
    latch.press("c2", 2.0)
    assert latch.pressers == ["c1", "c2"]
    assert latch.latched is not None and latch.latched.by == "c1"


def test_a_repeated_press_changes_nothing() -> None:
    """A duplicated press keeps the first press's time and reason."""
    latch = EstopLatch()
    first = latch.press("c1", 1.0, "first")
    assert latch.press("c1", 5.0, "again") == first
    assert latch.pressers == ["c1"]


def test_a_reset_clears_only_the_resetters_own_press() -> None:
    """c2 resets: c1's press stands, the latch stays latched."""
    latch = EstopLatch()
    latch.press("c1", 1.0)
    latch.press("c2", 2.0)
    cleared = latch.reset("c2", supervisor=False)
    assert [e.by for e in cleared] == ["c2"]
    assert latch.pressers == ["c1"] and latch.latched is not None


def test_a_non_presser_reset_is_refused_and_changes_nothing() -> None:
    """c3 never pressed: 403-class refusal naming the presser, latch unchanged."""
    latch = EstopLatch()
    latch.press("c1", 1.0)
    with pytest.raises(ResetRefused, match="c3 may not reset the e-stop pressed by c1"):
        latch.reset("c3", supervisor=False)
    assert latch.pressers == ["c1"]


def test_a_supervisors_reset_clears_every_press() -> None:
    """A supervisor releases all presses at once."""
    latch = EstopLatch()
    latch.press("c1", 1.0)
    latch.press("c2", 2.0)
    assert [e.by for e in latch.reset("boss", supervisor=True)] == ["c1", "c2"]
    assert latch.latched is None and latch.as_dict() is None


def test_a_reset_with_nothing_latched_is_refused() -> None:
    """A duplicated reset after the release is refused and changes nothing."""
    latch = EstopLatch()
    latch.press("c1", 1.0)
    latch.reset("c1", supervisor=False)
    with pytest.raises(NothingLatched, match="no e-stop is latched"):
        latch.reset("c1", supervisor=False)
    assert latch.latched is None


def test_the_notice_names_every_presser() -> None:
    """The frame every socket gets lists who holds the e-stop."""
    latch = EstopLatch()
    latch.press("c1", 1.0)
    latch.press("c3", 2.0)
    n = latch.notice()
    assert n["pressers"] == ["c1", "c3"] and "pressed by c1 and c3" in n["detail"]
