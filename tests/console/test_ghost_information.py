"""The ghost's information: the rule (mmteleop.console.agent.information), the status line and the
drawing (docs/console.md, "The panel"; docs/method.md, "Real links")."""

from __future__ import annotations

import warnings
from collections.abc import Iterator

import numpy as np
import pytest
import viser

from mmteleop.console.agent.book import Basis, GhostBasis
from mmteleop.console.agent.information import assess
from mmteleop.console.app.client import ClientStats
from mmteleop.console.app.client_ui import human_agent
from mmteleop.console.app.scene import GHOST_STYLE, ArmDrawing, ghost_style
from mmteleop.console.app.status_view import status_markdown
from mmteleop.grouping import group
from mmteleop.messages import StateSample
from mmteleop.robot_model.model import ArmModel
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario

KNOWN = Basis(GhostBasis.KNOWN, 30.0)


def test_a_sample_is_overdue_after_its_period_and_the_downlink_estimate() -> None:
    """The sample after t_m = 10 s is due by 10 + 0.05 + 2.5 s: complete up to then,
    incomplete since then after it, naming t_m."""
    assert assess("g1", KNOWN, 10.0, 2.5, 0.05, 12.55).complete
    info = assess("g1", KNOWN, 10.0, 2.5, 0.05, 12.56)
    assert not info.complete and info.since_s == pytest.approx(12.55)
    assert info.describe() == (
        "**information incomplete** since 12.6 s: nothing measured of g1 after 10.0 s "
        "(the next sample was due by 12.6 s)"
    )


def test_unknown_commands_make_it_incomplete_from_their_first_tick() -> None:
    """A gap in the commands (own plan standing in) from 11.2 s: incomplete since then;
    the earlier of the two causes is the time named."""
    gap = Basis(GhostBasis.OWN_PLAN, 11.15, 11.2)
    info = assess("g1", gap, 10.0, 2.5, 0.05, 12.0)
    assert not info.complete and info.since_s == pytest.approx(11.2) and info.own_plan
    assert "commands unknown from 11.2 s (own plan standing in)" in info.describe()
    both = assess("g1", Basis(GhostBasis.HOLD, None, 13.0), 10.0, 2.5, 0.05, 14.0)
    assert both.since_s == pytest.approx(12.55) and "hold assumed" in both.describe()


def test_no_measurement_is_no_ghost_and_a_bad_period_is_refused() -> None:
    info = assess("g1", Basis(GhostBasis.NONE), None, None, 0.05, 3.0)
    assert not info.measured and info.describe() == "information: no measured state yet"
    with pytest.raises(ValueError, match="sample_period_s must be a positive number"):
        assess("g1", KNOWN, 10.0, 2.5, 0.0, 12.0)


def _sample(t_m: float, q: list[float]) -> StateSample:
    z = [0.0] * len(q)
    return StateSample(object_id="g1", t_m=t_m, q=q, dq=z, q_ref=q, dq_ref=z, q_goal=q)


def test_the_status_line_follows_the_agent(panda: ArmModel) -> None:
    """An auxiliary's status (default scenario, c1 in an MM/SS group it does not lead):
    commands unknown since its measurement (nothing shared yet), and, once the next
    sample is overdue by its own downlink estimate, nothing measured after t_m."""
    sc = load_scenario(resolve_scenario("default"))
    agent = human_agent(sc, "c1")
    agent.handle(group(sc.schedule().assignments[0], sc.console_ids, sc.object_ids), "S", 0.0)
    agent.links.matrix.observe_delay("g1", "c1", 1.0, 1.0)
    agent.handle(_sample(1.0, [float(v) for v in panda.home]), "g1", 2.0)
    dt = agent.settings.sample_period_s
    stats = ClientStats()
    md = status_markdown(agent, 2.0, agent.basis(2.0), stats, loop_hz=30.0)
    assert f"**information incomplete** since {1.0 + dt:.1f} s: commands unknown" in md, md
    assert "nothing measured" not in md
    late = 1.0 + dt + 1.0 + 0.2
    md = status_markdown(agent, late, agent.basis(late), stats, loop_hz=30.0)
    assert (
        f"nothing measured of g1 after 1.0 s (the next sample was due by {1.0 + dt + 1.0:.1f} s)"
        in md
    ), md


@pytest.fixture(scope="module")
def server() -> Iterator[viser.ViserServer]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def test_the_ghost_is_drawn_uncertain_while_information_is_incomplete(
    server: viser.ViserServer, panda: ArmModel
) -> None:
    """On known commands the ghost is blue; with its next measurement overdue it turns
    greyish blue and fainter in the scene (the meshes viser sends); unsure commands keep
    their own colours."""
    d = ArmDrawing(server, "info/ghost", "panda", opacity=0.35, low_poly=True)
    d.set_q(np.array(panda.home))
    d.set_style(*ghost_style("known", True))
    assert all(m.color == GHOST_STYLE["known"][0] for m in d.meshes)
    d.set_style(*ghost_style("known", False))
    color, opacity = GHOST_STYLE["overdue"]
    assert all(m.color == color and m.opacity == opacity for m in d.meshes)
    assert opacity < GHOST_STYLE["known"][1] and color != GHOST_STYLE["known"][0]
    assert ghost_style("own_plan", False) == GHOST_STYLE["own_plan"]
    assert ghost_style("hold", False) == GHOST_STYLE["hold"]
