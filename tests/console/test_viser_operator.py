"""The human operator's logic: GUI target behaviour, IK, request gating, plan preview."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from mmteleop.console.app.client_ui import human_agent
from mmteleop.console.app.ik import solve_ik
from mmteleop.console.operators.operator import HumanBehaviour
from mmteleop.errors import ConfigError
from mmteleop.grouping import group
from mmteleop.messages import GroupTable, OperationRequest
from mmteleop.robot_model.model import ArmModel
from mmteleop.scenarios.schema.config import load_scenario

SCENARIO = "tests/e2e/handover.toml"


def test_behaviour_holds_seed_then_steps_to_sent_target(panda: ArmModel) -> None:
    """Before "Send" the target is the seeded goal; after, the sent target from its time on."""
    b = HumanBehaviour(panda)
    seed = np.array(panda.home) + 0.01
    b.seed(seed)
    q = np.array(panda.home) + 0.2
    b.set_target(q, t_from=5.0)
    out = b.targets(np.array([0.0, 4.99, 5.0, 9.0]))
    assert np.allclose(out[0], seed) and np.allclose(out[1], seed)
    assert np.allclose(out[2], q) and np.allclose(out[3], q)


def test_behaviour_clips_and_refuses_bad_targets(panda: ArmModel) -> None:
    """Targets are kept inside the limits; wrong sizes are refused with the reason."""
    b = HumanBehaviour(panda)
    got = b.set_target(np.full(7, 10.0), 0.0)
    assert np.all(got < panda.limits.upper)
    with pytest.raises(ConfigError, match="7 joint values"):
        b.set_target([0.0, 1.0], 1.0)


def test_ik_reaches_a_reachable_pose(panda: ArmModel) -> None:
    """Damped least squares moves the end effector 10 cm to within 1 mm."""
    q0 = np.array(panda.home)
    m = panda.ee_pose(q0)
    goal = pin.SE3(m.rotation, m.translation + np.array([0.05, 0.1, -0.05]))
    res = solve_ik(panda, q0, goal)
    assert res.converged
    assert np.linalg.norm(panda.ee_pose(res.q).translation - goal.translation) < 1e-3


def test_ik_reports_unreachable_pose_without_raising(panda: ArmModel) -> None:
    """A pose 3 m away gives the best effort and a large residual."""
    goal = pin.SE3(np.eye(3), np.array([3.0, 0.0, 0.5]))
    res = solve_ik(panda, np.array(panda.home), goal, max_iter=30)
    assert not res.converged and res.position_error_m > 1.0


def _table() -> GroupTable:
    sc = load_scenario(SCENARIO)
    return group(sc.schedule().assignments[0], sc.console_ids, sc.object_ids)


def test_agent_asks_only_when_the_operator_wants_control() -> None:
    """No request goes out until "Request control"; then one goes to the node."""
    sc = load_scenario(SCENARIO)
    agent = human_agent(sc, "c1")
    agent.handle(_table(), "S", 0.0)
    for t in np.arange(0.0, 3.0, 0.5):
        assert not any(isinstance(m, OperationRequest) for _, m in agent.on_timer(float(t)))
    out = agent.request_control(3.0)
    assert [(d, type(m)) for d, m in out] == [("S", OperationRequest)]


def test_monitor_request_goes_to_the_node() -> None:
    """A console in no group may still ask (the node answers why not)."""
    sc = load_scenario(SCENARIO)
    agent = human_agent(sc, "c2")
    agent.handle(_table(), "S", 0.0)
    assert agent.group is None and agent.may_request
    out = agent.request_control(1.0)
    assert len(out) == 1 and out[0][0] == "S" and isinstance(out[0][1], OperationRequest)
    assert not agent.may_send


def test_request_control_aims_at_the_arm_as_the_ghost_shows_it_now() -> None:
    """The person's target is seeded from the first sample's goal; when the arm has
    moved since (others commanded it), "Request control" must not pull it back: the
    target from then on is the predicted-now state, the first goal only before."""
    from mmteleop.messages import StateSample

    sc = load_scenario(SCENARIO)
    agent = human_agent(sc, "c1")
    agent.handle(_table(), "S", 0.0)
    obj = agent.object_id
    assert obj is not None
    home = np.array(agent.behaviours[obj].arm.home)

    def sample(t: float, q: np.ndarray) -> StateSample:
        z = [0.0] * len(q)
        return StateSample(object_id=obj, t_m=t, q=q.tolist(), dq=z, q_ref=q.tolist(),
                           dq_ref=z, q_goal=q.tolist(), w=z)  # fmt: skip

    agent.handle(sample(0.5, home), obj, 1.0)  # seeds the target at home
    moved = home + 0.3
    agent.handle(sample(5.5, moved), obj, 6.0)  # the arm is elsewhere now, at rest
    agent.request_control(6.0)
    b = agent.behaviours[obj]
    np.testing.assert_allclose(b.target(6.0), moved, atol=1e-6)
    np.testing.assert_allclose(b.target(0.0), home)  # history before the request kept
