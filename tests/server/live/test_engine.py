"""The live engine under a virtual clock: links, grants, leases, e-stop, resume."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mmteleop.errors import MMTeleopError
from mmteleop.messages import Command, CommandSequence, DelayProbe, OperationRequest, decode
from mmteleop.server.live.app import build_state
from mmteleop.server.live.estop import ResetRefused
from mmteleop.vtime import VirtualClock
from tests.server.live.conftest import Live, settings_for


def delivered(box: list[str], kind: str) -> list[dict]:
    """The ``deliver`` frames of message ``kind`` in ``box``."""
    out = []
    for text in box:
        f = json.loads(text)
        if f["type"] == "deliver" and f["msg"]["kind"] == kind:
            out.append(f)
    return out


def grant_c1(live: Live) -> list[str]:
    """Let c1 (the primary of sub-task 0) request and receive its grant."""
    box = live.attach("c1")
    live.advance(0.5)
    req = OperationRequest(console_id="c1", group_id="G1", object_ids=["g1"], t_s=0.5)
    live.state.engine.ingress("c1", "S", req, live.state.now())
    live.advance(1.0)
    return box


async def test_connect_sends_the_current_group_table(live: Live) -> None:
    """A console that connects gets the group table from S after the S -> console delay."""
    live.advance(0.2)
    box = live.attach("c2")
    assert delivered(box, "group_table") == []
    live.advance(0.3)
    (frame,) = delivered(box, "group_table")
    assert frame["src"] == "S" and 0.02 <= frame["t_due"] - frame["t_sent"] <= 0.04


async def test_console_to_console_relay_applies_the_pair_delay(live: Live) -> None:
    """A probe c1 -> c2 is relayed after exactly the c1->c2 delay (0.04 s)."""
    live.advance(1.0)
    box = live.attach("c2")
    probe = DelayProbe(sender="c1", receiver="c2", probe_id=0, t_send=1.0)
    due = live.state.engine.ingress("c1", "c2", probe, 1.0)
    assert due == pytest.approx(1.04)
    live.advance(1.039)
    assert [f for f in delivered(box, "delay_probe") if f["src"] == "c1"] == []
    live.advance(1.041)
    (frame,) = [f for f in delivered(box, "delay_probe") if f["src"] == "c1"]
    assert frame["t_due"] == pytest.approx(1.04)


async def test_grant_reaches_the_console_and_the_arm(live: Live) -> None:
    """c1's request is granted, the grant delivered, the arm told c1 may command."""
    box = grant_c1(live)
    assert len(delivered(box, "grant")) == 1
    assert live.state.engine.node.zeta()["o"]["c1"] == 1
    assert live.state.engine.remotes["g1"].permitted == {"c1"}


async def test_a_holder_that_vanishes_loses_its_queue_at_once(live: Live) -> None:
    """The holder's socket goes: its queued setpoints are dropped now (not at the lease's
    end), its grant is released, and the arm holds where it is."""
    box = grant_c1(live)
    eng = live.state.engine
    arm = eng.remotes["g1"]
    q0 = arm.plant.q.copy()
    target = [float(x) for x in q0]
    cmds = []
    for i in range(60):  # joint 1 moves 0.3 rad over 3 s
        q = list(target)
        q[1] += 0.3 * min(1.0, (i + 1) / 40)
        cmds.append(Command(index=i, q=q, t_e=1.3 + 0.05 * i))
    seq = CommandSequence(seq_id="c1-v", origin="c1", object_id="g1", commands=cmds, shared=False)
    eng.ingress("c1", "g1", seq, 1.0)
    live.advance(1.4)
    assert arm.queued > 40
    eng.disconnect("c1", box.append, 1.4)
    assert arm.queued == 0 and "c1" not in arm.permitted
    assert eng.node.zeta()["o"]["c1"] == 0
    q_held = arm.plant.q.copy()
    live.advance(4.5)
    assert abs(arm.plant.q - q_held).max() < 0.02  # the arm holds (no 0.3 rad move)
    assert abs(arm.plant.q[1] - q0[1]) < 0.05
    (row,) = [r.json() for r in eng.log.rows("dir = 'event' AND kind = 'vanished'")]
    assert row["dropped"]["g1"] > 40 and row["released"] == "G1"
    details = [r.json()["detail"] for r in eng.log.rows("dir = 'event' AND kind = 'released'")]
    assert details == ["c1 G1 released"]


async def test_a_replaced_socket_does_not_count_as_vanishing(live: Live) -> None:
    """A newer socket of the same console replaces the old one; the grant stays."""
    box = grant_c1(live)
    eng = live.state.engine
    box2: list[str] = []
    eng.connect("c1", box2.append, 1.0)
    eng.disconnect("c1", box.append, 1.0)  # the old socket closing after the new one
    assert eng.node.zeta()["o"]["c1"] == 1 and "c1" in eng.remotes["g1"].permitted


async def test_reconnect_with_the_same_console_resumes(live: Live) -> None:
    """After a reconnect the console is sent the group table again and can be granted."""
    box = grant_c1(live)
    live.state.engine.disconnect("c1", box.append, live.state.now())
    live.advance(5.0)
    box2 = live.attach("c1")
    live.advance(5.5)
    assert len(delivered(box2, "group_table")) == 1
    req = OperationRequest(console_id="c1", group_id="G1", object_ids=["g1"], t_s=5.5)
    live.state.engine.ingress("c1", "S", req, 5.5)
    live.advance(6.0)
    assert len(delivered(box2, "grant")) == 1


async def test_estop_latches_every_arm_and_tells_everyone_who(live: Live) -> None:
    """E-stop: arms refuse commands, every socket learns who pressed it, reset clears."""
    box1 = grant_c1(live)
    box3 = live.attach("c3")
    eng = live.state.engine
    eng.press_estop("c3", live.state.now(), "test")
    assert eng.remotes["g1"].estop_by == "c3"
    for box in (box1, box3):
        notice = json.loads(box[-1])
        assert notice["type"] == "notice" and notice["event"] == "estop" and notice["by"] == "c3"
    live.advance(3.0)
    assert eng.remotes["g1"].estop_by == "c3"  # latched: time alone does not clear it
    with pytest.raises(ResetRefused, match="c1 may not reset the e-stop pressed by c3"):
        eng.reset("c1", live.state.now())  # only who pressed it, or a supervisor
    assert eng.remotes["g1"].estop_by == "c3"
    eng.reset("c3", live.state.now())
    assert eng.remotes["g1"].estop_by is None and eng.estop is None
    assert json.loads(box3[-1])["event"] == "reset"
    with pytest.raises(MMTeleopError, match="no e-stop is latched"):
        eng.reset("c3", live.state.now())


async def test_requests_while_estopped_are_denied(live: Live) -> None:
    """An operation request reaching S during an e-stop is denied with reason estopped."""
    box = live.attach("c1")
    live.advance(0.5)
    live.state.engine.press_estop("c2", 0.5)
    req = OperationRequest(console_id="c1", group_id="G1", object_ids=["g1"], t_s=0.5)
    live.state.engine.ingress("c1", "S", req, 0.5)
    live.advance(1.0)
    (deny,) = delivered(box, "deny")
    assert deny["msg"]["reason"] == "estopped"
    assert live.state.engine.node.zeta()["o"]["c1"] == 0


async def test_every_message_in_and_out_is_in_the_log(live: Live) -> None:
    """Messages in, out, emitted, samples and grants are all committed rows."""
    grant_c1(live)
    log = live.state.log
    assert log.pending == 0
    for where in (
        "dir = 'in'",
        "dir = 'out'",
        "dir = 'emit'",
        "dir = 'sample'",
        "dir = 'event' AND kind = 'grant'",
    ):
        assert log.count(where) > 0, where
    sample = next(log.rows("dir = 'sample'"))
    assert decode(sample.body or "").kind == "state_sample"  # type: ignore[union-attr]


def test_restart_on_the_same_log_resumes_safely(tmp_path: Path) -> None:
    """A second run continues the session time, starts with no permissions, arm where it was."""
    clock = VirtualClock()
    state = build_state(settings_for(tmp_path), clock)
    eng = state.engine
    eng.connect("c1", [].append, 0.0)
    clock.advance_to(0.5)
    eng.ingress(
        "c1", "S", OperationRequest(console_id="c1", group_id="G1", object_ids=["g1"], t_s=0.5), 0.5
    )
    clock.advance_to(2.0)
    eng.pump(2.0)
    assert eng.node.zeta()["o"]["c1"] == 1
    last_q = eng.node.sigma["g1"].latest.q  # type: ignore[union-attr]
    state.log.close()

    clock2 = VirtualClock()
    state2 = build_state(settings_for(tmp_path), clock2)
    assert state2.log.resumed and state2.log.run == 2
    assert state2.now() > 2.0
    eng2 = state2.engine
    eng2.pump(state2.now())
    assert eng2.node.zeta()["o"] == {"c1": 0, "c2": 0, "c3": 0}
    assert eng2.remotes["g1"].permitted == set()
    assert abs(eng2.remotes["g1"].plant.q - last_q).max() < 1e-3
    state2.log.close()


async def test_no_permission_commands_are_refused_before_any_state_changes(live: Live) -> None:
    """Without a grant c2 may not command the arm: its sequence is refused with the
    reason, nothing is queued and the arm does not move."""
    box = live.attach("c2")
    live.advance(0.5)
    eng = live.state.engine
    assert not eng.rights.may_command("c2", "g1", 0.5)
    arm = eng.remotes["g1"]
    q0 = arm.plant.q.copy()
    q = [float(x) for x in q0]
    q[1] += 0.3
    cmds = [Command(index=i, q=q, t_e=1.5 + 0.05 * i) for i in range(20)]
    seq = CommandSequence(seq_id="c2-x", origin="c2", object_id="g1", commands=cmds, shared=False)
    eng.ingress("c2", "g1", seq, 0.5)
    live.advance(4.0)
    assert arm.queued == 0
    assert abs(arm.plant.q - q0).max() < 1e-3  # held: no 0.3 rad move
    (rej,) = delivered(box, "rejection")
    assert rej["msg"]["reason"] == "no_permission" and rej["msg"]["seq_id"] == "c2-x"
