"""The target a console shows is the target "Send" sends (real chromium, low-poly scene).

Scenario ``target_truth.toml``: c2 (scripted, waypoints) moves the Panda away from
home for 40 s while c1 watches; then c1 alone operates it. The person at c1 asks for
control, sees the target the agent holds (the arm where it is, not where c1 first
saw it), moves one joint's slider, plans, sends; the session log shows that only
that joint's commanded target changed.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mmteleop.console.app.viser_app import ConsoleApp
from mmteleop.console.operators.operator import HumanAgent
from mmteleop.robot_model.model import load_arm
from mmteleop.server.live.process import ServerProcess
from mmteleop.server.live.sessionlog import open_readonly
from tests.e2e.conftest import HERE, LiveSystem, running_consoles

pytestmark = pytest.mark.browser

SCENARIO = HERE / "target_truth.toml"
EDIT_RAD = 0.25  # [rad] how far the test moves joint 1 (well inside the Panda's limits)


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveSystem]:
    """Server on ``target_truth.toml``; c1 operated from the page, c2 scripted."""
    tmp = tmp_path_factory.mktemp("e2e_target")
    server = ServerProcess(SCENARIO, tmp / "session.sqlite")
    apps = [
        ConsoleApp(server.url, "c1", server.tokens["c1"], port=0, low_poly=True),
        ConsoleApp(server.url, "c2", server.tokens["c2"], port=0, low_poly=True, scripted=True),
    ]
    try:
        with running_consoles(server, apps) as sys_:
            yield sys_
    finally:
        server.stop()


def _agent(sys_: LiveSystem, c: str) -> HumanAgent:
    a = sys_.apps[c].client.human
    assert a is not None
    return a


def _sequences(log: Path, console: str) -> list[tuple[int, list[list[float]]]]:
    """Every command sequence ``console`` sent (log id, its setpoints), in log order."""
    db = open_readonly(log)
    try:
        rows = db.execute(
            "SELECT id, body FROM events WHERE dir = 'in' AND src = ? "
            "AND kind = 'command_sequence' ORDER BY id",
            (console,),
        ).fetchall()
    finally:
        db.close()
    return [(int(i), [c["q"] for c in json.loads(b)["commands"]]) for i, b in rows]


def _last_goal(log: Path, obj: str) -> np.ndarray:
    """The goal ``q_goal`` of the newest logged state sample of ``obj``."""
    db = open_readonly(log)
    try:
        row = db.execute(
            "SELECT body FROM events WHERE dir = 'sample' AND src = ? ORDER BY id DESC LIMIT 1",
            (obj,),
        ).fetchone()
    finally:
        db.close()
    return np.asarray(json.loads(row[0])["q_goal"], dtype=np.float64)


def _wait(pred: Any, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.1)


def _slider_values(page: Any) -> np.ndarray:
    boxes = page.locator('input[class*="NumberInput"]')
    return np.array([float(boxes.nth(i).input_value()) for i in range(boxes.count())])


def test_send_changes_only_the_edited_joint(browser: Any, live: LiveSystem) -> None:
    """Request control -> the sliders show the held target (the arm's pose, not home);
    move joint 1 -> Plan -> Send: in the session log c1's commanded target differs from
    the one it held before only in joint 1."""
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.goto(live.url("c1"))
    page.get_by_role("button", name="Request control").wait_for(timeout=30_000)
    a = _agent(live, "c1")

    def alone() -> bool:  # sub-task 1: c1 alone operates g1 (in sub-task 0 it is c2's aux)
        g = a.group
        return g is not None and list(g.consoles) == ["c1"]

    _wait(alone, 120, "c1's own sub-task (t >= 40 s)")
    page.get_by_role("button", name="Request control").click()
    page.get_by_text("holding control").wait_for(timeout=20_000)
    log = live.server.log
    b = a.behaviours["g1"]
    held = b.current.copy()  # the target c1 holds after the grant: the arm where it is
    goal = _last_goal(log, "g1")
    # Asking moves nothing: the held target is the arm's goal (to the console's rest
    # tolerance, mmteleop.console.agent.settings.REST_TOL_RAD, within which it sends nothing).
    assert np.abs(held - goal).max() < 1e-3, f"held {held.round(4)}, goal {goal.round(4)}"
    home = np.asarray(load_arm(a.objects["g1"].arm).home)
    assert np.abs(held - home).max() > 0.1, "the arm should have left home in sub-task 0"
    # What the page shows is that target (the number boxes round to the slider's step).
    _wait(
        lambda: np.abs(_slider_values(page) - held).max() < 1e-3,
        10,
        f"the sliders to show the held target {held.round(3)}",
    )
    box = page.locator('input[class*="NumberInput"]').first
    new = round(float(held[0]) + EDIT_RAD, 3)
    box.fill(f"{new}")
    box.press("Enter")
    app: ConsoleApp = live.apps["c1"]
    panel = app.panel
    assert panel is not None
    _wait(lambda: abs(panel.target[0] - new) < 1e-9, 10, "the slider's value in the panel")
    app._plan = None
    page.get_by_role("button", name="Plan", exact=True).click()
    _wait(lambda: app._plan is not None, 10, "the plan preview")
    plan = app._plan
    assert plan is not None
    np.testing.assert_allclose(plan.setpoints[-1][1:], held[1:], atol=1e-9)
    before = _sequences(log, "c1")
    last_before = before[-1][0] if before else -1
    goal = _last_goal(log, "g1")  # what the arm holds just before "Send"
    page.get_by_role("button", name="Send").click()

    def reached() -> bool:
        after = [q for i, q in _sequences(log, "c1") if i > last_before]
        return bool(after) and abs(after[-1][-1][0] - new) < 1e-9

    _wait(reached, 20, "c1's commands to reach the new joint-1 target")
    sent = np.asarray([q for i, q in _sequences(log, "c1") if i > last_before][-1][-1])
    changed = np.nonzero(np.abs(sent - goal) > 1e-3)[0]
    assert changed.tolist() == [0], f"sent {sent.round(4)}, arm's goal {goal.round(4)}"
    np.testing.assert_allclose(sent[1:], held[1:], atol=1e-9)  # exactly the held target
    assert sent[0] == pytest.approx(new, abs=1e-9)
    page.close()


def test_clicks_are_acknowledged_at_once_and_no_notice_covers_the_scene(
    browser: Any, live: LiveSystem
) -> None:
    """Software WebGL (SwiftShader): the page knows it, viser's "Software WebGL rendering
    detected" notice is hidden, and each click shows "pressed ..." within 1 s (the
    issue's bound for a person's click; benchmarks/bench_click.py measures the demo)."""
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.goto(live.url("c1"))
    button = page.get_by_role("button", name="Target = measured")
    button.wait_for(timeout=30_000)
    page.wait_for_function("() => window.__mmteleopSoftwareWebGL === true", timeout=10_000)
    page.get_by_text("WebGL in software (no GPU)").wait_for(timeout=10_000)
    page.wait_for_timeout(1500)  # viser shows its notice shortly after the page loads
    shown = page.evaluate(
        "() => [...document.querySelectorAll(\"[class*='Notification-root']\")]"
        ".filter((e) => e.offsetParent !== null && "
        "(e.textContent || '').includes('Software WebGL rendering detected')).length"
    )
    assert shown == 0
    panel = live.apps["c1"].panel
    assert panel is not None
    lat = []
    first = panel._clicks + 1  # the earlier test's clicks are counted too
    for k in range(first, first + 3):  # as benchmarks/bench_click.py: the real mouse
        box = button.bounding_box()
        assert box is not None
        t0 = time.perf_counter()
        page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        page.wait_for_function(
            "(n) => document.body.innerText.includes('(#' + n + ')')",
            arg=k,
            polling="raf",
            timeout=30_000,
        )
        lat.append(time.perf_counter() - t0)
        time.sleep(0.3)
    assert max(lat) <= 1.0, f"click acknowledged after {lat} s"
    page.close()
