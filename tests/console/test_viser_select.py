"""The "Command object" dropdown of an SM/MS console (no browser needed)."""

from __future__ import annotations

import warnings
from collections.abc import Iterator

import numpy as np
import pytest

from mmteleop.console.app.client_ui import human_agent
from mmteleop.console.app.viser_app import ConsoleApp
from mmteleop.console.operators.operator import HumanAgent, HumanBehaviour
from mmteleop.grouping import group
from mmteleop.messages import Grant
from mmteleop.scenarios.schema.config import load_scenario

SCENARIO = "scenarios/fig2_mmms.toml"


@pytest.fixture
def app() -> Iterator[tuple[ConsoleApp, HumanAgent]]:
    """c4's console in sub-task 2 (SM/MS group of g2, an xarm7, and g4, a UR5)."""
    sc = load_scenario(SCENARIO)
    a = ConsoleApp("http://127.0.0.1:1", "c4", "token", port=0, low_poly=True)
    agent = human_agent(sc, "c4")
    a.client.agent = agent
    a.client.scenario = sc
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        a._build()
    agent.handle(group(sc.schedule().assignments[1], sc.console_ids, sc.object_ids), "S", 0.0)
    yield a, agent
    assert a.viser is not None
    a.viser.stop()


def test_selecting_the_second_object_rebuilds_sliders_and_sends_to_it(
    app: tuple[ConsoleApp, HumanAgent],
) -> None:
    """Choosing the other arm gives its joint sliders and gizmo; Send reaches only it."""
    a, agent = app
    panel = a.panel
    assert panel is not None
    objs = agent.commanded()
    assert set(objs) == {"g2", "g4"}
    panel.set_objects(objs)
    assert panel.object_dd.visible and tuple(panel.object_dd.options) == objs
    first, second = objs
    a._select(agent, first)
    n_first = len(panel.sliders)
    a._select(agent, second)
    arm = agent.objects[second].arm
    assert panel.object_id == second and a.commanded_object(agent) == second
    assert len(panel.sliders) == a._views[second].measured.arm.nq != n_first
    assert arm == a._views[second].measured.arm.name
    assert not a._views[first].target.visible
    ee = a._views[second].measured.ee_world(panel.target).translation
    assert np.allclose(panel.gizmo.position, ee, atol=1e-5)

    b_first, b_second = agent.behaviours[first], agent.behaviours[second]
    assert isinstance(b_first, HumanBehaviour) and isinstance(b_second, HumanBehaviour)
    before = b_first.current.copy()
    g, table = agent.group, agent.table
    assert g is not None and table is not None
    grant = Grant(console_id=agent.id, group_id=g.group_id, object_ids=list(g.objects),
                  t_s=table.t_start, lease_s=10.0)  # fmt: skip
    agent.handle(grant, "S", table.t_start)
    assert agent.holding
    obj, q = panel.command()
    q = q + 0.1
    a._send(agent, q, 1.0, obj)
    assert np.allclose(b_second.current, b_second.clip(q))
    assert np.array_equal(b_first.current, before)
    assert a.gui_sends == 1


def test_single_object_hides_the_dropdown(app: tuple[ConsoleApp, HumanAgent]) -> None:
    """With one commanded object the dropdown is hidden."""
    a, _ = app
    assert a.panel is not None
    a.panel.set_objects(("g4",))
    assert not a.panel.object_dd.visible
