"""The mediation node: sub-task switching, requests, denials, permissions, σ."""

from __future__ import annotations

from mmteleop.messages import (
    Assignment,
    Deny,
    DenyReason,
    Grant,
    GroupTable,
    OperationRequest,
    Permission,
    PredictedTrajectory,
    Released,
    ReleaseReason,
    StateSample,
    SubtaskSchedule,
)
from mmteleop.server.node import MediationNode, NodeConfig

CONSOLES = ["c1", "c2", "c3", "c4"]
OBJECTS = ["g1", "g2", "g3", "g4"]


def fig2_schedule() -> SubtaskSchedule:
    needs = {"c1": ["g1", "g2", "g3"], "c2": ["g3"], "c3": ["g3"], "c4": ["g4"]}
    return SubtaskSchedule(
        assignments=[
            Assignment(t_start=0.0, t_end=10.0, needs=needs, primaries={"g3": "c2"}),
            Assignment(t_start=10.0, t_end=20.0, needs={"c1": ["g1"], "c4": ["g4"]}),
        ]
    )


def make_node(lease_s: float = 5.0) -> MediationNode:
    node = MediationNode(CONSOLES, OBJECTS, fig2_schedule(), NodeConfig(lease_s=lease_s))
    node.on_timer(0.0)
    return node


def sample(obj: str, t: float) -> StateSample:
    q = [0.0] * 7
    return StateSample(object_id=obj, t_m=t, q=q, dq=q, q_ref=q, dq_ref=q, q_goal=q)


def request(
    node: MediationNode, console: str, objects: list[str], src: str | None = None, t: float = 1.0
) -> list:
    table = node.table
    assert table is not None
    grp = table.group_of_console(console)
    gid = grp.group_id if grp else "G?"
    msg = OperationRequest(console_id=console, group_id=gid, object_ids=objects, t_s=t)
    return node.handle(msg, src or console, t)


def test_first_timer_groups_and_broadcasts_the_table() -> None:
    """At t=0 every console receives the Fig. 2 group table."""
    node = MediationNode(CONSOLES, OBJECTS, fig2_schedule())
    out = node.on_timer(0.0)
    tables = [(dst, m) for dst, m in out if isinstance(m, GroupTable)]
    assert sorted(dst for dst, _ in tables) == CONSOLES
    table = tables[0][1]
    assert [(g.consoles, g.objects) for g in table.groups] == [
        (["c1"], ["g1", "g2"]),
        (["c2", "c3"], ["g3"]),
        (["c4"], ["g4"]),
    ]


def test_grant_carries_other_groups_states_and_sets_permission() -> None:
    """A grant sends the latest measured states of the other groups' objects."""
    node = make_node()
    node.handle(sample("g4", 0.5), "g4", 0.6)
    node.handle(sample("g1", 0.5), "g1", 0.6)
    out = request(node, "c1", ["g1", "g2"])
    (grant,) = [m for _, m in out if isinstance(m, Grant)]
    assert [s.object_id for s in grant.states] == ["g4"]
    perms = {m.object_id: m.consoles for _, m in out if isinstance(m, Permission)}
    assert perms == {"g1": ["c1"], "g2": ["c1"]}
    assert node.zeta()["o"]["c1"] == 1 and node.zeta()["v"] == {"g1": 1, "g2": 1, "g3": 0, "g4": 0}


def test_request_for_objects_of_another_group_is_denied() -> None:
    """c1 only monitors g3 (it went to the MM/SS group)."""
    node = make_node()
    ((dst, deny),) = request(node, "c1", ["g3"])
    assert dst == "c1" and isinstance(deny, Deny)
    assert deny.reason is DenyReason.OBJECTS_NOT_IN_GROUP
    assert node.zeta()["o"]["c1"] == 0


def test_auxiliary_request_must_come_through_the_primary() -> None:
    """In MM/SS an auxiliary asking the node directly is denied; via the primary it joins."""
    node = make_node()
    ((_, deny),) = request(node, "c3", ["g3"])
    assert isinstance(deny, Deny) and deny.reason is DenyReason.NOT_PRIMARY
    request(node, "c2", ["g3"])
    out = request(node, "c3", ["g3"], src="c2")
    grants = [(dst, m.console_id) for dst, m in out if isinstance(m, Grant)]
    assert grants == [("c2", "c3")]  # the answer travels back through the primary
    assert node.zeta()["o"]["c3"] == 1


def test_subtask_switch_releases_and_regroups() -> None:
    """At the window boundary holders are released and the new table is sent."""
    node = make_node()
    request(node, "c1", ["g1", "g2"])
    assert node.next_timer() <= 10.0
    out = node.on_timer(10.0)
    released = [m for _, m in out if isinstance(m, Released)]
    assert [(m.console_id, m.reason) for m in released] == [("c1", ReleaseReason.SUBTASK_SWITCH)]
    assert node.table is not None and node.table.subtask_index == 1
    ((_, deny),) = request(node, "c2", ["g3"], t=11.0)
    assert isinstance(deny, Deny) and deny.reason is DenyReason.NOT_IN_GROUP


def test_silent_holder_loses_the_lease() -> None:
    """No message from the holder for lease_s: released, object told nobody may command."""
    node = make_node(lease_s=3.0)
    request(node, "c4", ["g4"], t=1.0)
    assert node.next_timer() == 1.0 or node.next_timer() <= 4.0
    out = node.on_timer(4.0)
    rel = [m for _, m in out if isinstance(m, Released)]
    assert rel and rel[0].reason is ReleaseReason.LEASE_EXPIRED
    assert [m.consoles for _, m in out if isinstance(m, Permission)] == [[]]


def test_measured_states_replace_predicted_ones_at_the_same_stamp() -> None:
    """σ keeps a measurement where a prediction had the same time stamp."""
    node = make_node()
    q = [0.1] * 7
    pred = PredictedTrajectory(
        console_id="c4",
        object_id="g4",
        seq_id="s",
        t=[1.0, 1.5],
        q=[q, q],
        t_s=0.9,
        t_E_stable_pred=1.5,
    )
    node.handle(pred, "c4", 1.0)
    node.handle(sample("g4", 1.0), "g4", 1.2)
    entries = node.sigma["g4"].entries()
    assert [(e.t, e.measured) for e in entries] == [(1.0, True), (1.5, False)]
    assert node.sigma["g4"].replaced == 1
