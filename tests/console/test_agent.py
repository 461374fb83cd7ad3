"""A console's operator logic in isolation: roles, requests, timing, planning bounds."""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.console.agent.agent import ConsoleAgent
from mmteleop.console.agent.settings import AgentSettings
from mmteleop.console.operators.behaviours import make_behaviour
from mmteleop.console.rules.planning import ACCEL_MAX, SPEED_FRAC, track_many
from mmteleop.errors import ConfigError
from mmteleop.messages import (
    Deny,
    DenyReason,
    Group,
    GroupKind,
    GroupRoles,
    GroupTable,
    OperationRequest,
)
from mmteleop.robot_model.model import load_arm
from mmteleop.robot_model.plant import PlantConfig


def agent(cid: str, **cfg: object) -> ConsoleAgent:
    arm = load_arm("panda")
    return ConsoleAgent(
        cid,
        ["c1", "c2", "c3"],
        {"g1": PlantConfig(gravity=False)},
        make_behaviour("idle", arm),
        settings=AgentSettings(**cfg),
    )  # type: ignore[arg-type]


def mm_table() -> GroupTable:
    g = Group(
        group_id="G1",
        group_kind=GroupKind.MM_SS,
        consoles=["c1", "c2", "c3"],
        objects=["g1"],
        primary="c1",
    )
    return GroupTable(subtask_index=0, t_start=0.0, t_end=100.0, groups=[g])


def roles(tau_T: float = 5.0) -> GroupRoles:
    return GroupRoles(
        group_id="G1",
        primary="c1",
        k_p=2.0,
        tau_T_s=tau_T,
        t_s=0.0,
        roles={"c1": "primary", "c2": "auxiliary", "c3": "observer"},
    )


def test_primary_refuses_an_observers_request_with_the_reason() -> None:
    """An observer (Eq. 20) asking the primary is denied, naming the rule."""
    p = agent("c1")
    p.handle(mm_table(), "S", 0.1)
    p.view.roles = roles()
    req = OperationRequest(console_id="c3", group_id="G1", object_ids=["g1"], t_s=0.2)
    ((dst, deny),) = p.handle(req, "c3", 0.3)
    assert dst == "c3" and isinstance(deny, Deny) and deny.reason is DenyReason.OBSERVER
    assert "Eq. 20" in deny.detail


def test_primary_forwards_an_auxiliarys_request_to_the_node() -> None:
    """Auxiliary requests go through the primary (METHOD §6)."""
    p = agent("c1")
    p.handle(mm_table(), "S", 0.1)
    p.view.roles = roles()
    req = OperationRequest(console_id="c2", group_id="G1", object_ids=["g1"], t_s=0.2)
    assert p.handle(req, "c2", 0.3) == [("S", req)]


def test_roles_follow_the_primarys_announcement() -> None:
    """Auxiliaries take role and tau_T from the primary; before it they may not command."""
    a = agent("c2")
    a.handle(mm_table(), "S", 0.1)
    assert a.role.name == "OBSERVER" and a.tau_T() is None
    a.handle(roles(tau_T=7.5), "c1", 1.0)
    assert a.role.name == "AUXILIARY" and a.tau_T() == 7.5
    o = agent("c3")
    o.handle(mm_table(), "S", 0.1)
    o.handle(roles(), "c1", 1.0)
    assert o.role.name == "OBSERVER"


def test_auxiliary_execution_time_includes_the_primarys_processing() -> None:
    """Eq. 23: an auxiliary's lead is tau_T + dt_p plus its link to the primary; the
    primary's is tau_T."""
    a = agent("c2", primary_processing_s=0.02, threshold="paper")
    a.handle(mm_table(), "S", 0.1)
    a.handle(roles(tau_T=7.5), "c1", 1.0)
    a.links.matrix.observe_delay("c2", "c1", 0.3, 1.0)
    assert a.timing.lead(7.5) == pytest.approx(7.82)
    p = agent("c1", primary_processing_s=0.02)
    p.handle(mm_table(), "S", 0.1)
    assert p.timing.lead(7.5) == pytest.approx(7.5)


def test_k_p_must_exceed_one() -> None:
    """k_p <= 1 is refused with the rule (Eq. 22)."""
    with pytest.raises(ConfigError, match="k_p must be > 1"):
        AgentSettings(k_p=1.0)


def test_planned_setpoints_respect_speed_and_acceleration_bounds() -> None:
    """The planner's setpoints never exceed SPEED_FRAC of vmax nor ACCEL_MAX."""
    arm = load_arm("panda")
    dt = 0.05
    targets = np.tile(arm.home + 0.8, (200, 1))
    targets[100:] = arm.home - 0.5  # a sudden change of mind
    q, v = track_many(np.array(arm.home), np.zeros(7), targets, arm.limits.velocity, dt)
    steps = np.diff(np.vstack([arm.home, q]), axis=0) / dt
    assert np.all(np.abs(steps) <= SPEED_FRAC * arm.limits.velocity + 1e-9)
    assert np.all(np.abs(np.diff(v, axis=0)) <= ACCEL_MAX * dt + 1e-9)
    np.testing.assert_allclose(q[99], arm.home + 0.8, atol=1e-6)  # arrives, no overshoot
    np.testing.assert_allclose(q[-1], arm.home - 0.5, atol=1e-6)
