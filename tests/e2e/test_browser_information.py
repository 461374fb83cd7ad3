"""A console whose link goes silent says so in the browser, and its ghost turns pale
(docs/console.md, "The panel"; docs/method.md, "Real links").

The server process is paused (SIGSTOP) for a few seconds: nothing reaches the
consoles, as on a link gone dark. c1's newest measurement is soon older than a sample
period plus its downlink estimate (the hand-over scenario's links take about 0.1 s),
so its page must read "information incomplete since ...: nothing measured of g1
after ..." and its ghost must be drawn in the overdue style; once the server runs
again, samples arrive and the ghost is drawn as before.
"""

from __future__ import annotations

import signal
import time
from typing import Any

import pytest

from mmteleop.console.app.scene import GHOST_STYLE
from tests.e2e.conftest import LiveSystem

pytestmark = pytest.mark.browser

PAUSE_S = 4.0  # [s] far above a sample period plus the links' 0.1 s, far below the lease


@pytest.fixture(scope="module")
def page(browser: Any, live_system: LiveSystem) -> Any:
    p = browser.new_page(viewport={"width": 1280, "height": 800})
    p.goto(live_system.url("c1"))
    p.get_by_role("button", name="Request control").wait_for(timeout=30_000)
    return p


def _style(live_system: LiveSystem) -> Any:
    return live_system.call(lambda: live_system.apps["c1"]._views["g1"].predicted.style)


def test_a_silent_link_reads_incomplete_and_draws_the_ghost_pale(
    page: Any, live_system: LiveSystem
) -> None:
    page.get_by_text("rests on: all commands known").first.wait_for(timeout=20_000)
    page.get_by_text("information complete").first.wait_for(timeout=10_000)
    assert _style(live_system) == GHOST_STYLE["known"]
    proc = live_system.server.proc
    proc.send_signal(signal.SIGSTOP)
    try:
        page.get_by_text("nothing measured of g1 after").first.wait_for(timeout=10_000)
        assert page.get_by_text("information incomplete since").count() >= 1
        end = time.monotonic() + 5.0
        while _style(live_system) != GHOST_STYLE["overdue"] and time.monotonic() < end:
            time.sleep(0.1)
        assert _style(live_system) == GHOST_STYLE["overdue"]
        time.sleep(max(0.0, PAUSE_S - 2.0))
    finally:
        proc.send_signal(signal.SIGCONT)
    page.get_by_text("information complete").first.wait_for(timeout=20_000)
    end = time.monotonic() + 10.0
    while _style(live_system) != GHOST_STYLE["known"] and time.monotonic() < end:
        time.sleep(0.1)
    assert _style(live_system) == GHOST_STYLE["known"]
