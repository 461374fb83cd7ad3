"""Per-group request queue, grants, leases and ζ bits (Eqs. 17-19)."""

from __future__ import annotations

import pytest

from mmteleop.arbiter import ArbiterEvent, DecisionKind, GroupArbiter, GroupState
from mmteleop.errors import ProtocolError
from mmteleop.messages import Group, GroupKind, OperationRequest, ReleaseReason


def mm_group() -> Group:
    return Group(
        group_id="G1",
        group_kind=GroupKind.MM_SS,
        consoles=["c1", "c2", "c3"],
        objects=["g1"],
        primary="c1",
    )


def sm_group() -> Group:
    return Group(
        group_id="G2",
        group_kind=GroupKind.SM_MS,
        consoles=["c4"],
        objects=["g2", "g3"],
        primary=None,
    )


def req(console: str, group: Group, t: float = 0.0) -> OperationRequest:
    return OperationRequest(
        console_id=console, group_id=group.group_id, object_ids=list(group.objects), t_s=t
    )


def test_grant_sets_o_and_v_bits_together() -> None:
    """A grant sets the console's o bit and every object's v bit at once."""
    g = sm_group()
    arb = GroupArbiter(g, lease_s=5.0)
    assert arb.o_bits == {"c4": 0} and arb.v_bits == {"g2": 0, "g3": 0}
    (d,) = arb.handle(ArbiterEvent.REQUEST, 1.0, request=req("c4", g))
    assert d.kind is DecisionKind.GRANT and d.console == "c4"
    assert arb.o_bits == {"c4": 1} and arb.v_bits == {"g2": 1, "g3": 1}
    arb.handle(ArbiterEvent.RELEASE, 2.0, console="c4")
    assert arb.o_bits == {"c4": 0} and arb.v_bits == {"g2": 0, "g3": 0}


def test_auxiliary_waits_in_arrival_order_until_the_primary_holds() -> None:
    """δ_i keeps arrival order; auxiliaries join once the primary is granted."""
    g = mm_group()
    arb = GroupArbiter(g, lease_s=5.0)
    d1 = arb.handle(ArbiterEvent.REQUEST, 1.0, request=req("c2", g))
    d2 = arb.handle(ArbiterEvent.REQUEST, 1.1, request=req("c3", g))
    assert [(d.kind, d.console, d.position) for d in d1] == [(DecisionKind.QUEUED, "c2", 1)]
    assert [(d.kind, d.console, d.position) for d in d2][-1] == (DecisionKind.QUEUED, "c3", 2)
    assert [r.console_id for r in arb.queue] == ["c2", "c3"]
    d3 = arb.handle(ArbiterEvent.REQUEST, 1.2, request=req("c1", g))
    assert [(d.kind, d.console) for d in d3] == [
        (DecisionKind.GRANT, "c1"),
        (DecisionKind.GRANT, "c2"),
        (DecisionKind.GRANT, "c3"),
    ]
    assert arb.o_bits == {"c1": 1, "c2": 1, "c3": 1}


def test_illegal_event_raises_and_leaves_state_unchanged() -> None:
    """Releasing a free group is refused; queue, holders and state stay as they were."""
    g = mm_group()
    arb = GroupArbiter(g, lease_s=5.0)
    arb.handle(ArbiterEvent.REQUEST, 1.0, request=req("c2", g))
    before = (arb.state, list(arb.queue), dict(arb.holders))
    with pytest.raises(ProtocolError, match="state 'free' refuses event 'release'"):
        arb.handle(ArbiterEvent.RELEASE, 2.0, console="c2")
    assert (arb.state, list(arb.queue), dict(arb.holders)) == before


def test_lease_expires_when_holder_is_silent() -> None:
    """A holder that is not heard from for lease_s loses the permission."""
    g = sm_group()
    arb = GroupArbiter(g, lease_s=5.0)
    arb.handle(ArbiterEvent.REQUEST, 1.0, request=req("c4", g))
    arb.touch("c4", 3.0)
    assert arb.next_expiry() == pytest.approx(8.0)
    with pytest.raises(ProtocolError, match="no lease"):
        arb.handle(ArbiterEvent.EXPIRE, 7.9)
    (d,) = arb.handle(ArbiterEvent.EXPIRE, 8.0)
    assert d.kind is DecisionKind.RELEASED and d.reason is ReleaseReason.LEASE_EXPIRED
    assert arb.state is GroupState.FREE


def test_primary_release_ends_the_shared_operation() -> None:
    """When the primary releases, every auxiliary holder is released too."""
    g = mm_group()
    arb = GroupArbiter(g, lease_s=5.0)
    arb.handle(ArbiterEvent.REQUEST, 1.0, request=req("c1", g))
    arb.handle(ArbiterEvent.REQUEST, 1.1, request=req("c2", g))
    out = arb.handle(ArbiterEvent.RELEASE, 2.0, console="c1")
    assert {d.console for d in out if d.kind is DecisionKind.RELEASED} == {"c1", "c2"}
    assert arb.state is GroupState.FREE


def test_close_releases_holders_and_drops_queue() -> None:
    """A sub-task switch releases everyone and drops waiting requests; the group is closed."""
    g = mm_group()
    arb = GroupArbiter(g, lease_s=5.0)
    arb.handle(ArbiterEvent.REQUEST, 1.0, request=req("c3", g))
    out = arb.handle(ArbiterEvent.CLOSE, 2.0)
    assert [(d.kind, d.console) for d in out] == [(DecisionKind.DROPPED, "c3")]
    with pytest.raises(ProtocolError, match="closed"):
        arb.handle(ArbiterEvent.REQUEST, 3.0, request=req("c1", g))


def test_request_from_outside_the_group_is_refused() -> None:
    """A console that is not a member cannot be queued."""
    g = sm_group()
    arb = GroupArbiter(g, lease_s=5.0)
    with pytest.raises(ProtocolError, match="not in group G2"):
        arb.handle(ArbiterEvent.REQUEST, 1.0, request=req("c1", g))
    assert not arb.queue
