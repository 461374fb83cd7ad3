"""The permission life cycle's table (console/agent/permission.py)."""

from __future__ import annotations

import pytest

from mmteleop.console.agent.permission import TRANSITIONS, PermEvent, Permission, PermState
from mmteleop.console.agent.settings import DENY_BACKOFF_S, REQUEST_RETRY_S
from mmteleop.errors import ProtocolError


def test_every_answer_is_taken_in_every_state() -> None:
    """Answers cross on the links: a grant, queued, deny or release is never an error."""
    for state in PermState:
        for event in (PermEvent.GRANT, PermEvent.QUEUED, PermEvent.DENY, PermEvent.RELEASED):
            assert (state, event) in TRANSITIONS


@pytest.mark.parametrize(
    ("state", "event"), [(PermState.HOLDING, PermEvent.ASK), (PermState.FREE, PermEvent.RELEASE)]
)
def test_own_acts_that_make_no_sense_raise(state: PermState, event: PermEvent) -> None:
    p = Permission()
    p.state = state
    with pytest.raises(ProtocolError, match=event.value):
        p.handle(event, 1.0)


def test_ask_waits_for_the_retry_time() -> None:
    p = Permission()
    assert p.may_ask(0.0)
    p.handle(PermEvent.ASK, 1.0)
    assert not p.may_ask(1.0 + REQUEST_RETRY_S - 0.01)
    assert p.may_ask(1.0 + REQUEST_RETRY_S)
    p.handle(PermEvent.QUEUED, 2.0)  # queued: still waiting, the retry time runs on
    assert p.state is PermState.ASKED and p.may_ask(1.0 + REQUEST_RETRY_S)


def test_deny_backs_off_longer_than_no_answer() -> None:
    p = Permission()
    p.handle(PermEvent.ASK, 0.0)
    p.handle(PermEvent.DENY, 1.0)
    assert p.state is PermState.DENIED and p.pending
    assert not p.may_ask(1.0 + REQUEST_RETRY_S + DENY_BACKOFF_S - 0.01)
    assert p.may_ask(1.0 + REQUEST_RETRY_S + DENY_BACKOFF_S)
    p.handle(PermEvent.RETRY, 2.0)  # the operator asks anew: the back-off ends
    assert p.state is PermState.FREE and p.may_ask(2.0)


def test_a_deny_that_crossed_the_grant_leaves_the_holder_holding() -> None:
    p = Permission()
    p.handle(PermEvent.ASK, 0.0)
    p.handle(PermEvent.GRANT, 1.0)
    p.handle(PermEvent.DENY, 1.1)
    assert p.holding and not p.may_ask(100.0)


@pytest.mark.parametrize("end", [PermEvent.RELEASED, PermEvent.RELEASE, PermEvent.TABLE])
def test_holding_ends_free(end: PermEvent) -> None:
    p = Permission()
    p.handle(PermEvent.ASK, 0.0)
    p.handle(PermEvent.GRANT, 1.0)
    p.handle(end, 2.0)
    assert p.state is PermState.FREE and p.may_ask(2.0)


def test_a_primary_relays_for_its_group_and_its_operator_joins_and_leaves() -> None:
    """An MM/SS primary whose operator does not want control holds for its auxiliaries
    (RELAYING), which is not HOLDING: it plans nothing of its own."""
    p = Permission()
    p.handle(PermEvent.RELAY, 0.0)
    assert p.state is PermState.RELAY_ASKED and not p.pending
    assert not p.may_ask(REQUEST_RETRY_S - 0.01) and p.may_ask(REQUEST_RETRY_S)
    p.handle(PermEvent.GRANT, 1.0)
    assert p.relaying and p.holds_group and not p.holding and not p.may_ask(100.0)
    p.handle(PermEvent.DENY, 1.1)  # a deny that crossed the grant
    assert p.relaying
    p.handle(PermEvent.JOIN, 2.0)  # the operator wants control: already held
    assert p.holding and p.holds_group
    p.handle(PermEvent.LEAVE, 3.0)  # and gives it back: the group keeps it
    assert p.relaying
    p.handle(PermEvent.RELEASED, 4.0)
    assert p.state is PermState.FREE


def test_an_operator_who_asks_takes_over_a_relay_request() -> None:
    p = Permission()
    p.handle(PermEvent.RELAY, 0.0)
    p.handle(PermEvent.RETRY, 1.0)  # "Request control" while the group's request is out
    p.handle(PermEvent.ASK, 1.0)
    p.handle(PermEvent.GRANT, 2.0)
    assert p.holding
