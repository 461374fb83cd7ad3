"""An MM/SS primary whose operator does not want control relays for its auxiliaries
(docs/method.md, "Requests and permission"; Eq. 24 without the primary's term)."""

from __future__ import annotations

import numpy as np

from mmteleop.console.agent.agent import ConsoleAgent
from mmteleop.console.agent.permission import PermState
from mmteleop.messages import (
    Command,
    CommandSequence,
    OperationRequest,
    Release,
)
from mmteleop.robot_model.plant import PlantConfig
from tests.console.test_agent_timing import grant, home, mm_table, run_timers, sample, sent_to
from tests.console.test_agent_timing import steady as steady_link
from tests.console.test_intent import AtRest


def idle_primary() -> tuple[ConsoleAgent, AtRest]:
    person = AtRest(False, False)  # a person at the GUI who has not asked
    p = ConsoleAgent("c1", ["c1", "c2", "c3"], {"g1": PlantConfig(gravity=False)}, person)
    steady_link(p, "c2", 0.3, now=-40.0)
    steady_link(p, "c3", 0.5, now=-20.0)
    steady_link(p, "g1", 1.5, now=0.0)
    p.handle(mm_table(), "S", 0.05)
    p.handle(sample(0.05), "g1", 0.1)
    p.on_timer(0.2)  # announces the roles
    return p, person


def aux_request(cid: str, t: float) -> OperationRequest:
    return OperationRequest(console_id=cid, group_id="G1", object_ids=["g1"], t_s=t)


def aux_chunk(cid: str, t_es: list[float], offset: float) -> CommandSequence:
    q = (home() + offset).tolist()
    cmds = [Command(index=i, q=q, t_e=t) for i, t in enumerate(t_es)]
    return CommandSequence(seq_id=f"{cid}-1", origin=cid, object_id="g1", commands=cmds,
                           shared=False)  # fmt: skip


def test_an_idle_primary_never_asks_by_itself() -> None:
    p, _ = idle_primary()
    out = run_timers(p, 0.3, 30.0)
    assert not [m for _, m in out if isinstance(m, OperationRequest)]


def test_an_auxiliarys_request_makes_the_idle_primary_ask_for_the_group() -> None:
    p, _ = idle_primary()
    req = aux_request("c2", 1.0)
    out = p.handle(req, "c2", 1.0)
    own = OperationRequest(console_id="c1", group_id="G1", object_ids=["g1"], t_s=1.0)
    assert out == [("S", own), ("S", req)]  # its own first, so the auxiliary joins at once
    assert p.permission.state is PermState.RELAY_ASKED
    assert p.handle(aux_request("c3", 1.5), "c3", 1.5) == [("S", aux_request("c3", 1.5))]
    p.handle(grant("c1", 2.0), "S", 2.0)
    assert p.permission.relaying and not p.holding


def test_a_relaying_primary_plans_nothing_and_forwards_eq24_of_the_auxiliaries() -> None:
    p, _ = idle_primary()
    p.handle(aux_request("c2", 1.0), "c2", 1.0)
    p.handle(grant("c1", 2.0), "S", 2.0)
    assert not sent_to(run_timers(p, 2.0, 4.0), "g1")  # nothing of its own
    t_es = [10.0, 10.05, 10.1]
    assert p.handle(aux_chunk("c2", t_es, 0.02), "c2", 4.0)  # c2 the only active one:
    p.handle(aux_chunk("c3", [10.2], 0.04), "c3", 4.1)  # complete at once
    out = p.handle(aux_chunk("c2", [10.2], 0.02), "c2", 4.2)
    (fused,) = sent_to(out, "g1")
    assert fused.shared and fused.origin == "c1" and fused.fused_from == ["c2", "c3"]
    # The mean of the two, through the stream's acceleration bound (from c2's 0.02).
    np.testing.assert_allclose(fused.commands[0].q, home() + 0.03, atol=5e-4)
    assert p.counts.sent == 0 and p.counts.fused == 1


def test_the_operator_joins_and_leaves_without_a_message() -> None:
    p, person = idle_primary()
    p.handle(aux_request("c2", 1.0), "c2", 1.0)
    p.handle(grant("c1", 2.0), "S", 2.0)
    person.wants = True
    assert p.ask(3.0) == [] and p.holding  # the group's permission is held already
    assert sent_to(run_timers(p, 3.0, 8.0), "g1")  # it plans and fuses its own now
    person.wants = False
    assert p.release(8.0) == []  # the auxiliary still wants: no release to the node
    assert p.permission.relaying


def test_with_no_auxiliary_asking_the_operators_release_goes_to_the_node() -> None:
    p, person = idle_primary()
    person.wants = True
    p.ask(1.0)
    p.handle(grant("c1", 2.0), "S", 2.0)
    person.wants = False
    out = p.release(3.0)
    assert [type(m) for _, m in out] == [Release] and p.permission.state is PermState.FREE
