"""A session's end shows everywhere ("session ended at T s"); a looped one never ends.

* the console panel: badge, answer and status say it; nothing may be sent;
* the overview page's clock (``clockText`` in server/live/static/overview.js);
* the terminal of ``up`` (:func:`mmteleop.cli.launch.announce_end`);
* ``up --loop`` (scripts/up): tests/scenarios/test_looping.py.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import subprocess
from pathlib import Path

import httpx
import pytest

from mmteleop.cli.launch import announce_end
from mmteleop.console.app.client import ClientStats
from mmteleop.console.app.client_ui import human_agent
from mmteleop.console.app.controls import ConsolePanel
from mmteleop.console.app.status_view import panel_view
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario

JS = Path(__file__).resolve().parents[2] / "server" / "live" / "static" / "overview.js"


def test_the_panel_says_the_session_ended_and_offers_nothing() -> None:
    sc = load_scenario(resolve_scenario("default"))
    agent = human_agent(sc, "c1")
    kw = {"estop": None, "loop_hz": 30.0}
    before = panel_view(agent, 599.0, ClientStats(), ended_at=sc.duration_s, **kw)
    assert before.ended is None
    v = panel_view(agent, 601.0, ClientStats(), ended_at=sc.duration_s, **kw)
    assert v.ended == "session ended at 600 s"
    assert not (v.may_request or v.may_send or v.may_edit or v.holding)
    assert "session ended at 600 s" in v.status_md and "session ended at 600 s" in v.answer
    badge = ConsolePanel._badge_html(v.role, v.group, v.holding, v.ended)
    assert "session ended at 600 s" in badge and "holding control" not in badge


def test_the_overview_clock_says_the_session_ended() -> None:
    exe = shutil.which("node")
    if exe is None:
        pytest.skip("node (JavaScript) not installed")
    s = {"t": 612.3, "subtask": None}
    cases = {"ended": {"status": "ended", "duration_s": 600.0}, "ok": {"status": "ok"}}
    script = (
        f"const {{ clockText }} = require({json.dumps(str(JS))});"
        f"const c = {json.dumps(cases)}; const s = {json.dumps(s)};"
        "process.stdout.write(JSON.stringify([clockText(s, c.ended), clockText(s, c.ok)]));"
    )
    out = subprocess.run([exe, "-e", script], capture_output=True, text=True, check=True)
    ended, running = json.loads(out.stdout)
    assert ended.startswith("session ended at 600.0 s")
    assert running.startswith("t = 612.3 s")


def test_up_prints_the_end_once_health_says_ended(capsys: pytest.CaptureFixture[str]) -> None:
    answers = iter(["ok", "ok", "ended"])

    def health(request: httpx.Request) -> httpx.Response:
        assert request.url.path == "/health"
        return httpx.Response(200, json={"status": next(answers), "duration_s": 600.0})

    line = asyncio.run(
        announce_end("http://127.0.0.1:1", period_s=0.0, transport=httpx.MockTransport(health))
    )
    assert line.startswith("session ended at 600 s")
    assert "session ended at 600 s" in capsys.readouterr().out
