"""The demo of ``mmteleop up --scripted c2,c3`` in a real browser: the ghost leads the arm.

``mmteleop server`` on the default scenario (one Panda shared by c1, c2, c3; 1.5-3 s
delays), c1's console for a person and c2's, c3's operated by their scripted
behaviours (``ConsoleApp(scripted=True)``, what ``up --scripted`` runs), headless
Debian chromium on c1's page. While the arm moves, the measured arm (as it was
``now - t_m`` ago) and the predicted-now ghost must stand apart in the scene, by
what the arm moves in that time:

* the scripts' own trajectory says how far (the arm runs the fused intent at its
  execution times, so between ``t_m`` and now it moves about ``B(now) - B(t_m)``,
  ``B`` the scripted tour): the ghost must lead by at least half that when it is
  over 0.15 rad, and its end effector stand over 3 cm from the measured one;
* the arm's velocity limits bound it from above: no joint of the ghost may lead the
  measurement by more than ``v_max * (now - t_m)`` (plus one 50 ms command period).

The poses are read from the viser scene nodes the browser draws (the frames'
``position`` / ``wxyz``), and c1's page is saved as a screenshot: in the test's own
folder, or as the README's ``docs/img/demo_console.png`` with ``MMTELEOP_UPDATE_DOCS=1``.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mmteleop.console.app.viser_app import ConsoleApp
from mmteleop.scenarios.schema.agents import scripted_intent
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.server.live.process import ServerProcess
from tests.e2e.conftest import LiveSystem, running_consoles

pytestmark = pytest.mark.browser

SCREENSHOT = Path(__file__).resolve().parents[2] / "docs" / "img" / "demo_console.png"
LEAD_FRACTION = 0.5  # the ghost leads by at least this share of the scripts' motion
MOVING_RAD = 0.15  # [rad] the scripts move a joint this far in the measurement's age
APART_M = 0.03  # [m] end effectors of ghost and measured arm at least this far apart
WAIT_S = 150.0  # [s] longest wait for such a moment (the tour dwells between moves)


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveSystem]:
    path = resolve_scenario("default")
    server = ServerProcess(path, tmp_path_factory.mktemp("demo") / "session.sqlite")
    apps = [
        ConsoleApp(server.url, c, server.tokens[c], port=0, low_poly=True, scripted=c != "c1")
        for c in ("c1", "c2", "c3")
    ]
    try:
        with running_consoles(server, apps) as live:
            yield live
    finally:
        server.stop()


def _snapshot(app: ConsoleApp) -> dict[str, Any] | None:
    """On the consoles' loop: what c1's scene shows of g1 now."""
    agent = app.client.human
    if agent is None or not app.client.connected or "g1" not in agent.latest:
        return None
    meas, ghost = app.drawing("g1", "measured"), app.drawing("g1", "predicted")
    if meas.q is None or ghost.q is None or not ghost.visible:
        return None
    return {
        "now": app.client.now(),
        "t_m": agent.latest["g1"].t_m,
        "q_meas": meas.q,
        "q_ghost": ghost.q,
        "ee_meas": meas.scene_ee(),
        "ee_ghost": ghost.scene_ee(),
    }


def test_the_ghost_leads_the_measured_arm_while_scripts_move_it(
    browser: Any, demo: LiveSystem, tmp_path: Path
) -> None:
    """c2 and c3 move the arm; c1's page shows the ghost ahead of the measured arm."""
    sc = load_scenario(resolve_scenario("default"))
    tour = scripted_intent(sc, "c2")
    arm = demo.apps["c1"].drawing("g1", "measured").arm
    v_max = np.asarray(arm.limits.velocity)
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.goto(demo.url("c1"))
    page.get_by_role("button", name="Request control").wait_for(timeout=60_000)
    end = time.monotonic() + WAIT_S
    best: dict[str, Any] | None = None
    seen = 0
    while time.monotonic() < end:
        s = demo.call(lambda: _snapshot(demo.apps["c1"]))
        time.sleep(0.2)
        if s is None:
            continue
        seen += 1
        age = s["now"] - s["t_m"]
        lead = np.abs(s["q_ghost"] - s["q_meas"])
        # The arm cannot outrun its velocity limits: an upper bound, at every moment.
        bound = v_max * (age + sc.method.command_period_s) + 1e-3
        assert (lead <= bound).all(), (lead, bound, age)
        script = tour.targets("g1", np.array([s["now"], s["t_m"]]))
        expected = float(np.abs(script[0] - script[1]).max())
        apart = float(np.linalg.norm(s["ee_ghost"] - s["ee_meas"]))
        if expected >= MOVING_RAD and lead.max() >= LEAD_FRACTION * expected and apart > APART_M:
            best = s | {"expected": expected, "lead": float(lead.max()), "apart": apart}
            break
    assert seen > 0, "c1's scene never showed g1 with its ghost"
    assert best is not None, f"the ghost never led the moving arm visibly in {WAIT_S:g} s"
    assert best["now"] - best["t_m"] > 1.0  # the measurement is seconds old
    # The arm's label reads seconds: "g1: measured 2.1 s ago · ghost: ..."
    label = str(demo.call(lambda: demo.apps["c1"].label("g1")))
    assert re.search(r"measured [1-9]\d*\.\d s ago", label), label
    shot = SCREENSHOT if os.environ.get("MMTELEOP_UPDATE_DOCS") else tmp_path / SCREENSHOT.name
    # Headless chromium renders in software, and viser says so in a notification that
    # a person can close, as here: the picture shows the console, not this host.
    page.evaluate(
        "document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())"
    )
    page.wait_for_timeout(300)
    page.screenshot(path=str(shot))
    assert shot.stat().st_size > 10_000
    page.close()
