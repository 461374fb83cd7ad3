"""Copies of a message change nothing at a console (docs/method.md, "Real links").

Real links duplicate messages, and the method's redundancy (``copies``) sends every
critical message several times: a copy of a table, an answer, a refusal, a report or
an auxiliary's chunk must leave the console as the first one left it.
"""

from __future__ import annotations

import numpy as np

from mmteleop.console.agent.agent import ConsoleAgent
from mmteleop.console.agent.permission import PermState
from mmteleop.console.agent.settings import AgentSettings
from mmteleop.console.operators.behaviours import make_behaviour
from mmteleop.messages import (
    Command,
    CommandSequence,
    ExecutionReport,
    ExecutionStatus,
    Grant,
    Group,
    GroupKind,
    GroupTable,
    Rejection,
    RejectReason,
    Released,
    ReleaseReason,
)
from mmteleop.robot_model.model import load_arm
from mmteleop.robot_model.plant import PlantConfig


def _agent(cid: str = "c1", **cfg: object) -> ConsoleAgent:
    return ConsoleAgent(
        cid,
        ["c1", "c2"],
        {"g1": PlantConfig(gravity=False)},
        make_behaviour("idle", load_arm("panda")),
        settings=AgentSettings(**cfg),  # type: ignore[arg-type]
    )


def _sm_table() -> GroupTable:
    g = Group(group_id="G1", group_kind=GroupKind.SM_SS, consoles=["c1"], objects=["g1"])
    return GroupTable(subtask_index=0, t_start=0.0, t_end=100.0, groups=[g])


def _mm_table() -> GroupTable:
    g = Group(
        group_id="G1",
        group_kind=GroupKind.MM_SS,
        consoles=["c1", "c2"],
        objects=["g1"],
        primary="c1",
    )
    return GroupTable(subtask_index=0, t_start=0.0, t_end=100.0, groups=[g])


def _grant(t: float) -> Grant:
    return Grant(console_id="c1", group_id="G1", object_ids=["g1"], t_s=t, lease_s=10.0)


def _released(t: float) -> Released:
    return Released(console_id="c1", group_id="G1", reason=ReleaseReason.RELEASED, t_s=t)


def test_a_copy_of_the_table_keeps_the_grant() -> None:
    """A second copy of the current table is not a new sub-task: the grant stands."""
    a = _agent()
    a.handle(_sm_table(), "S", 0.1)
    a.handle(_grant(0.5), "S", 0.6)
    assert a.permission.state is PermState.HOLDING
    a.handle(_sm_table(), "S", 0.9)  # the copy, a little later
    assert a.permission.state is PermState.HOLDING
    assert a.duplicates["group_table"] == 1


def test_the_table_resent_after_a_reconnect_is_news() -> None:
    """After a reconnect the node revoked the grant; the re-sent table says so."""
    a = _agent()
    a.handle(_sm_table(), "S", 0.1)
    a.handle(_grant(0.5), "S", 0.6)
    a.expect_table_resend()
    a.handle(_sm_table(), "S", 5.0)
    assert a.permission.state is PermState.FREE


def test_a_late_copy_of_a_released_does_not_end_a_newer_grant() -> None:
    """Grant, Released, Grant again; then the Released's copy arrives: still holding."""
    a = _agent()
    a.handle(_sm_table(), "S", 0.1)
    a.handle(_grant(1.0), "S", 1.1)
    a.handle(_released(2.0), "S", 2.1)
    a.handle(_grant(3.0), "S", 3.1)
    a.handle(_released(2.0), "S", 3.5)  # overtaken: issued before the grant
    assert a.permission.state is PermState.HOLDING


def test_a_late_copy_of_a_grant_does_not_revive_a_released_permission() -> None:
    """Grant, Released; then the Grant's copy arrives: the permission stays given back."""
    a = _agent()
    a.handle(_sm_table(), "S", 0.1)
    a.handle(_grant(1.0), "S", 1.1)
    a.handle(_released(2.0), "S", 2.1)
    a.handle(_grant(1.0), "S", 2.5)
    assert a.permission.state is PermState.FREE


def test_a_copy_of_a_refusal_or_report_counts_once() -> None:
    """A refusal's copy neither counts again nor re-anchors again; a report likewise."""
    a = _agent()
    a.handle(_sm_table(), "S", 0.1)
    rej = Rejection(
        rejected_by="g1",
        console_id="c1",
        rejected_kind="command_sequence",
        seq_id="c1-1",
        index=3,
        reason=RejectReason.TOO_FAST,
        detail="too fast",
        t_s=2.0,
    )
    rep = ExecutionReport(
        object_id="g1",
        seq_id="c1-1",
        index=5,
        status=ExecutionStatus.STABLE,
        t_r=1.0,
        t_E=2.0,
        t_E_stable=3.0,
    )
    for t in (2.1, 2.2, 2.4):
        a.handle(rej, "g1", t)
        a.handle(rep, "g1", t + 1.0)
    assert a.counts.rejected == 1 and a.counts.stable == 1


def test_a_copy_of_an_auxiliarys_chunk_is_neither_new_nor_late() -> None:
    """The primary takes an auxiliary's setpoints once; a copy arriving after the tick
    was fused and sent is not counted late (the original was on time)."""
    p = _agent("c1")
    p.handle(_mm_table(), "S", 0.1)
    q = np.zeros(7).tolist()
    cmds = [Command(index=i, q=q, t_e=5.0 + 0.05 * i, t_s=1.0) for i in range(3)]
    seq = CommandSequence(seq_id="c2-1", origin="c2", object_id="g1", commands=cmds, shared=False)
    p.fusion.take_aux(seq, "c2", 1.5)
    p.fusion._sent_tick = round(5.1 / 0.05)  # those ticks have been fused and sent
    p.fusion.take_aux(seq, "c2", 6.0)  # the copy
    assert p.fusion.counts.late["c2"] == 0 and p.fusion.counts.duplicates == 3
