"""Operator consoles in a real browser (Debian chromium, Playwright, low-poly scene).

One live system per module (``conftest.live_system``): ``mmteleop server`` on the
hand-over scenario (c1 operates g1 in sub-task 0; c2 only monitors it) and the
viser consoles of c1 and c2. The tests run in file order and build on each other:
c1 gets control, sends a target, and c2's request is refused meanwhile.
"""

from __future__ import annotations

import time
from typing import Any

import pytest

from mmteleop.console.operators.operator import HumanAgent
from mmteleop.server.live.sessionlog import open_readonly
from tests.e2e.conftest import ARTIFACTS, LiveSystem

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def pages(browser: Any, live_system: LiveSystem) -> dict[str, Any]:
    """One open page per console, GUI loaded."""
    out = {}
    for c in ("c1", "c2"):
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(live_system.url(c))
        page.get_by_role("button", name="Request control").wait_for(timeout=30_000)
        out[c] = page
    return out


def _agent(sys_: LiveSystem, c: str) -> HumanAgent:
    a = sys_.apps[c].client.human
    assert a is not None
    return a


def _logged_commands(sys_: LiveSystem, console: str) -> int:
    db = open_readonly(sys_.server.log)
    try:
        row = db.execute(
            "SELECT COUNT(*) FROM events "
            "WHERE dir = 'in' AND src = ? AND kind = 'command_sequence'",
            (console,),
        ).fetchone()
        return int(row[0])
    finally:
        db.close()


def test_console_page_loads_with_webgl_and_gui(pages: dict[str, Any]) -> None:
    """The console page has a WebGL canvas and the operator controls."""
    page = pages["c1"]
    assert page.evaluate("() => !!document.createElement('canvas').getContext('webgl2')")
    assert page.locator("canvas").count() >= 1
    for name in ("Request control", "Release", "Plan", "Send", "E-STOP"):
        assert page.get_by_role("button", name=name, exact=True).count() == 1, name
    assert page.get_by_role("slider").count() == 7
    page.get_by_text("Console c1").wait_for()
    # the low-poly page hides viser's idle background quad (mmteleop.console.app.scene's page
    # script)
    page.wait_for_function(
        """() => {
          const s = window.__viserMutable && window.__viserMutable.scene;
          const bg = s && s.children.find((o) => o.material && o.material.uniforms
                                               && o.material.uniforms.depthMap !== undefined);
          return window.__mmteleopIdleBackground === true && bg !== undefined && !bg.visible;
        }""",
        timeout=10_000,
    )


def test_request_control_is_granted(pages: dict[str, Any], live_system: LiveSystem) -> None:
    """Clicking "Request control" makes the node grant c1 (answer shown, badge updated)."""
    page = pages["c1"]
    page.get_by_role("button", name="Request control").click()
    try:
        page.get_by_text("granted").wait_for(timeout=15_000)
    except Exception as err:
        a = _agent(live_system, "c1")
        cl = live_system.apps["c1"].client
        raise AssertionError(
            f"{a.last_answer} {cl.actions_sent} {a.group} {a.want_control} "
            f"{list(cl.stats.errors)[-3:]} {cl.connected} {dict(cl.stats.received)}"
        ) from err
    page.get_by_text("holding control").wait_for(timeout=5_000)
    assert _agent(live_system, "c1").holding


def test_second_console_is_refused_while_first_holds(
    pages: dict[str, Any], live_system: LiveSystem
) -> None:
    """c2 (monitoring g1 in this sub-task) asks while c1 holds control: the node denies it."""
    page = pages["c2"]
    page.get_by_text("monitor").first.wait_for(timeout=10_000)
    page.get_by_role("button", name="Request control").click()
    page.get_by_text("denied").wait_for(timeout=15_000)
    page.get_by_text("not_in_group").wait_for()
    assert _agent(live_system, "c1").holding
    assert not _agent(live_system, "c2").holding
    assert page.get_by_role("button", name="Send").is_disabled()


def test_slider_and_send_produce_a_logged_command(
    pages: dict[str, Any], live_system: LiveSystem
) -> None:
    """Moving joint 1 and pressing "Send" reaches the arm as a logged command sequence."""
    page = pages["c1"]
    before = _logged_commands(live_system, "c1")
    box = page.locator('input[class*="NumberInput"]').first
    box.fill("0.3")
    box.press("Enter")
    panel = live_system.apps["c1"].panel
    assert panel is not None
    end = time.monotonic() + 5
    while abs(panel.target[0] - 0.3) > 1e-6 and time.monotonic() < end:
        time.sleep(0.05)
    assert panel.target[0] == pytest.approx(0.3)
    send = page.get_by_role("button", name="Send")
    assert send.is_enabled()
    send.click()
    end = time.monotonic() + 15
    while _logged_commands(live_system, "c1") <= before and time.monotonic() < end:
        time.sleep(0.2)
    assert _logged_commands(live_system, "c1") > before
    agent = _agent(live_system, "c1")
    assert live_system.apps["c1"].gui_sends >= 1 and agent.counts.sent > 0


def test_the_ghost_says_what_it_rests_on(pages: dict[str, Any], live_system: LiveSystem) -> None:
    """c1 alone operates g1: its ghost rests on known commands (blue, a status line and
    the label say so, the basis plot is there); c2 monitors g1 without a ghost."""
    from mmteleop.console.app.scene import GHOST_STYLE

    page = pages["c1"]
    page.get_by_text("rests on: all commands known").first.wait_for(timeout=10_000)
    page.get_by_text("ghost: commands known ahead").first.wait_for(timeout=5_000)
    view = live_system.apps["c1"]._views["g1"]
    assert view.predicted.visible and view.predicted.style == GHOST_STYLE["known"]
    pages["c2"].get_by_text("no measured state yet").first.wait_for(timeout=10_000)


def test_the_arm_label_is_page_text_not_canvas_pixels(
    pages: dict[str, Any], live_system: LiveSystem
) -> None:
    """The arm's label is an element of the page at the arm's base, with the console's
    label text: the browser draws it at the screen's resolution, not in the canvas
    (viser's own labels are, so a ``fixedDpr=0.5`` page blurred them)."""
    page = pages["c1"]
    app = live_system.apps["c1"]
    box = page.locator('[data-testid="scene-label"]')
    box.first.wait_for(state="visible", timeout=10_000)
    assert box.count() == 1 and "fixedDpr=0.5" in page.url
    # The label's ages tick on, and the page shows a text a moment after the console
    # sets it: the page's text must be one the console has set, read around it.
    first = str(live_system.call(lambda: app.label("g1")))
    assert first.startswith("g1")
    said = {first}
    end = time.monotonic() + 5
    shown = box.first.inner_text()
    while shown not in said and time.monotonic() < end:
        said.add(str(live_system.call(lambda: app.label("g1"))))
        shown = box.first.inner_text()
        said.add(str(live_system.call(lambda: app.label("g1"))))
        time.sleep(0.05)
    assert shown in said, (shown, sorted(said))
    # on the canvas, where the arm's base (the scene origin) projects
    where = page.evaluate(
        """() => {
          const m = window.__viserMutable, r = m.canvas.getBoundingClientRect();
          const b = document.querySelector('[data-testid="scene-label"]').getBoundingClientRect();
          const v = m.nodeRefFromName["/g1_label"].getWorldPosition(m.camera.position.clone())
            .project(m.camera);
          return { x: r.left + (v.x + 1) / 2 * r.width, y: r.top + (1 - v.y) / 2 * r.height,
                   left: b.left, bottom: b.bottom,
                   labels: Object.values(window.__viserSceneTree.getState())
                     .filter((n) => n && n.message && n.message.type === "LabelMessage").length };
        }"""
    )
    assert abs(where["left"] - where["x"]) <= 2 and abs(where["bottom"] - where["y"]) <= 2
    assert where["labels"] == 0  # no label drawn into the canvas


def test_plan_previews_without_sending(pages: dict[str, Any], live_system: LiveSystem) -> None:
    """A new target and "Plan": the console previews the setpoints "Send" would make
    (ending at the target) and their predicted path, and sends nothing."""
    page = pages["c1"]
    app = live_system.apps["c1"]
    box = page.locator('input[class*="NumberInput"]').first
    box.fill("0.1")
    box.press("Enter")
    panel = app.panel
    assert panel is not None
    end = time.monotonic() + 5
    while abs(panel.target[0] - 0.1) > 1e-6 and time.monotonic() < end:
        time.sleep(0.05)
    assert panel.target[0] == pytest.approx(0.1)
    sends = app.gui_sends
    app._plan = None
    page.get_by_role("button", name="Plan", exact=True).click()
    end = time.monotonic() + 10
    while app._plan is None and time.monotonic() < end:
        time.sleep(0.05)
    plan = app._plan
    assert plan is not None
    assert plan.setpoints.shape[1] == 7 and len(plan.t_e) == len(plan.setpoints) >= 1
    assert plan.setpoints[-1][0] == pytest.approx(0.1, abs=1e-3)  # it ends at the target
    assert (plan.t_e[1:] > plan.t_e[:-1]).all() and plan.q.shape[1] == 7
    time.sleep(1.0)
    agent = _agent(live_system, "c1")
    assert app.gui_sends == sends  # previewing is not sending:
    assert agent.behaviours["g1"].current[0] == pytest.approx(0.3)  # still the sent target


def test_screenshot_artefact(pages: dict[str, Any]) -> None:
    """A screenshot of c1's console is written to artifacts/ (after the arm started moving)."""
    page = pages["c1"]
    page.wait_for_timeout(1500)
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / "console_c1.png"
    page.screenshot(path=str(path))
    pages["c2"].screenshot(path=str(ARTIFACTS / "console_c2.png"))
    assert path.stat().st_size > 10_000


def _events(sys_: LiveSystem, kind: str) -> list[str]:
    db = open_readonly(sys_.server.log)
    try:
        rows = db.execute(
            "SELECT src FROM events WHERE dir = 'event' AND kind = ? ORDER BY id", (kind,)
        ).fetchall()
        return [r[0] for r in rows]
    finally:
        db.close()


def test_estop_from_any_console_holds_the_arm_until_reset(
    pages: dict[str, Any], live_system: LiveSystem
) -> None:
    """c2 (only monitoring) presses E-STOP: it is latched for everyone, c1 may not send,
    the arm holds its goal; "Reset e-stop" releases it."""
    c1, c2 = pages["c1"], pages["c2"]
    c2.get_by_role("button", name="E-STOP", exact=True).click()
    end = time.monotonic() + 10
    while "c2" not in _events(live_system, "estop") and time.monotonic() < end:
        time.sleep(0.1)
    assert "c2" in _events(live_system, "estop")
    c1.get_by_text("latched").first.wait_for(timeout=10_000)
    send = c1.get_by_role("button", name="Send")
    end = time.monotonic() + 5
    while send.is_enabled() and time.monotonic() < end:
        time.sleep(0.1)
    assert send.is_disabled()
    agent = _agent(live_system, "c1")
    time.sleep(1.5)  # samples taken after the latch have arrived
    goal = list(agent.latest["g1"].q_goal)
    time.sleep(1.5)
    assert list(agent.latest["g1"].q_goal) == goal  # the arm holds one goal
    c2.get_by_role("button", name="Reset e-stop", exact=True).click()
    end = time.monotonic() + 10
    while "c2" not in _events(live_system, "reset") and time.monotonic() < end:
        time.sleep(0.1)
    assert "c2" in _events(live_system, "reset")
    c1.get_by_text("e-stop: released").wait_for(timeout=10_000)
