"""An operator plugs into the agent through the public IntentSource interface."""

from __future__ import annotations

import numpy as np

from mmteleop.console.agent.agent import ConsoleAgent
from mmteleop.console.agent.intent import IntentSource
from mmteleop.messages import Grant, Group, GroupKind, GroupTable, OperationRequest, Release
from mmteleop.robot_model.model import load_arm
from mmteleop.robot_model.plant import PlantConfig
from tests.console.test_agent_timing import sample, steady


class AtRest:
    """An operator whose intent holds the home pose; it says whether it wants control."""

    def __init__(self, wants: bool | None, releases: bool) -> None:
        self.wants, self.releases_at_rest = wants, releases
        self.home = np.array(load_arm("panda").home)

    def targets(self, obj: str, times: np.ndarray) -> np.ndarray:
        return np.tile(self.home, (len(times), 1))

    def wants_control(self) -> bool | None:
        return self.wants


def sm_agent(intent: IntentSource) -> ConsoleAgent:
    a = ConsoleAgent("c1", ["c1"], {"g1": PlantConfig(gravity=False)}, intent)
    g = Group(group_id="G1", group_kind=GroupKind.SM_SS, consoles=["c1"], objects=["g1"])
    a.handle(GroupTable(subtask_index=0, t_start=0.0, t_end=100.0, groups=[g]), "S", 0.0)
    a.handle(sample(0.0), "g1", 0.1)
    return a


def requests(out: list) -> list[OperationRequest]:
    return [m for _, m in out if isinstance(m, OperationRequest)]


def test_the_protocol_is_what_the_agent_takes() -> None:
    assert isinstance(AtRest(None, True), IntentSource)


def test_a_scripted_operator_at_rest_does_not_ask() -> None:
    assert requests(sm_agent(AtRest(None, True)).on_timer(1.0)) == []


def test_an_operator_who_wants_control_asks_at_rest() -> None:
    out = sm_agent(AtRest(True, False)).on_timer(1.0)
    assert [r.group_id for r in requests(out)] == ["G1"]


def test_an_operator_who_does_not_want_control_never_asks() -> None:
    a = sm_agent(AtRest(False, False))
    assert all(requests(a.on_timer(t)) == [] for t in np.arange(1.0, 30.0, 0.5))


def test_release_at_rest_only_when_the_source_says_so() -> None:
    """At rest with nothing planned, a scripted holder releases at once; a person's not."""
    for releases in (True, False):
        a = sm_agent(AtRest(True, releases))
        steady(a, "g1", 0.2, now=2.0)
        a.on_timer(2.0)
        a.handle(Grant(console_id="c1", group_id="G1", object_ids=["g1"], t_s=2.0, lease_s=30.0),
                 "S", 2.2)  # fmt: skip
        out = a.on_timer(2.5)
        released = [m for _, m in out if isinstance(m, Release)]
        assert bool(released) is releases and a.holding is not releases
