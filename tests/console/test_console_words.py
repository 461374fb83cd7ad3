"""Words and pictures an operator understands: the symbols explained where they
appear, an auxiliary told that its command is fused (weight, result), the plots in
session seconds, a legend in the scene."""

from __future__ import annotations

import html

import numpy as np

from mmteleop.console.app.client import ClientStats
from mmteleop.console.app.client_ui import human_agent
from mmteleop.console.app.controls import SESSION_X, _axes
from mmteleop.console.app.scene import (
    LEGEND,
    MEASURED,
    MONITOR,
    PREDICTED,
    SHARED,
    TARGET,
    legend_js,
)
from mmteleop.console.app.status_view import GLOSSARY, fusion_text, status_markdown
from mmteleop.grouping import group
from mmteleop.messages import GroupRole, GroupRoles
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario


def _aux_c1() -> object:
    sc = load_scenario(resolve_scenario("default"))
    agent = human_agent(sc, "c1")
    agent.handle(group(sc.schedule().assignments[0], sc.console_ids, sc.object_ids), "S", 0.0)
    g = agent.group
    assert g is not None and g.primary == "c2"
    roles = GroupRoles(
        group_id=g.group_id,
        primary="c2",
        roles={"c1": GroupRole.AUXILIARY, "c2": GroupRole.PRIMARY, "c3": GroupRole.OBSERVER},
        k_p=1.5,
        tau_T_s=3.0,
        t_s=1.0,
    )
    agent.handle(roles, "c2", 1.0)
    assert agent.role is GroupRole.AUXILIARY
    return agent


def test_an_auxiliary_is_told_its_command_is_fused_and_with_which_weight() -> None:
    agent = _aux_c1()
    line = fusion_text(agent)  # type: ignore[arg-type]
    assert line is not None
    assert "primary c2 fuses it" in line and "Eq. 24" in line
    assert "your weight 0.50 of 2 commanding consoles" in line  # equal weights, c3 observes
    md = status_markdown(agent, 2.0, agent.basis(2.0), ClientStats(), loop_hz=30.0)  # type: ignore[attr-defined,arg-type]
    assert md.startswith("**fused**")


def test_the_status_explains_its_symbols() -> None:
    for word in ("*tau_T*", "*k_p*", "*R*", "*MM/SS*", "*SM/SS*", "ghost"):
        assert word in GLOSSARY, word
    sc = load_scenario(resolve_scenario("default"))
    agent = human_agent(sc, "c1")
    md = status_markdown(agent, 1.0, agent.basis(1.0), ClientStats(), loop_hz=30.0)
    assert GLOSSARY in md
    assert fusion_text(agent) is None  # a monitor: nothing fused


def test_plots_count_session_seconds_not_dates() -> None:
    assert SESSION_X == {"x": {"time": False}}
    x_axis, _ = _axes("s")
    assert x_axis["label"] == "session time [s]"


def test_the_scene_legend_names_every_colour() -> None:
    assert [c for c, _ in LEGEND] == [MEASURED, PREDICTED, TARGET, SHARED, MONITOR]
    js = legend_js()
    for c, text in LEGEND:
        assert f"rgb{c}" in js and html.escape(text) in js
    assert np.all([len(t) > 10 for _, t in LEGEND])


def test_the_camera_frames_one_arm() -> None:
    """A narrower field of view than viser's 75 deg default frames a single arm."""
    import viser

    from mmteleop.console.app.scene import setup_stage

    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        setup_stage(srv, 1, low_poly=True)
        assert np.degrees(srv.initial_camera.fov) == np.float64(40.0)
    finally:
        srv.stop()
