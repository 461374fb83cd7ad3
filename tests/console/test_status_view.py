"""The console's status texts, ``up --scripted`` names and a scripted console's agent."""

from __future__ import annotations

import asyncio
import re
from pathlib import Path

import numpy as np
import pytest

from mmteleop.cli.launch import parse_scripted
from mmteleop.console.app.client import ClientStats
from mmteleop.console.app.client_ui import OperatorClient, human_agent
from mmteleop.console.app.status_view import clock_text, panel_view, status_markdown
from mmteleop.errors import ConfigError
from mmteleop.grouping import group
from mmteleop.messages import encode
from mmteleop.scenarios.schema.agents import build_agent, scripted_intent
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.server.live.process import ServerProcess

HANDOVER = Path(__file__).resolve().parents[1] / "e2e" / "handover.toml"


def test_scripted_names_are_checked_and_ordered() -> None:
    """``--scripted`` keeps the scenario's order; unknown names are all named."""
    consoles = ("c1", "c2", "c3")
    assert parse_scripted("c3, c2", consoles) == ["c2", "c3"]
    assert parse_scripted(None, consoles) == [] and parse_scripted("", consoles) == []
    with pytest.raises(ConfigError, match=r"--scripted names c9, x, .*consoles: c1, c2, c3"):
        parse_scripted("c2,c9,x", consoles)


def test_clock_text_reads_ms_with_the_sync_bound() -> None:
    """The offset to the server in ms with ± half the round trip; unknown says so."""
    s = ClientStats(offset_s=-869.7552, sync_error_s=0.00042, wall_offset_s=0.00013)
    assert clock_text(s) == "+0.1 ms ± 0.4 ms"
    assert clock_text(ClientStats()) == "not synchronised yet"
    assert clock_text(ClientStats(sync_error_s=0.002)) == "synchronised ± 2.0 ms"


def test_status_names_ghost_clock_and_delays_in_seconds() -> None:
    """The status says what the ghost rests on, the clock in ms, the delays in s."""
    sc = load_scenario(resolve_scenario("default"))
    agent = human_agent(sc, "c1")
    agent.handle(group(sc.schedule().assignments[0], sc.console_ids, sc.object_ids), "S", 0.0)
    stats = ClientStats(sync_error_s=0.0003, wall_offset_s=-0.0002)
    md = status_markdown(agent, 3.0, agent.basis(3.0), stats, loop_hz=31.6)
    assert "**ghost** rests on: no measured state yet" in md
    assert "offset to the server -0.2 ms ± 0.3 ms" in md
    assert "**delays**: to g1 - · from g1 - · **loop tau_T -** · consoles c2 -, c3 - · node -" in md
    for src, dst, d in (("c1", "g1", 1.5), ("g1", "c1", 2.04), ("c1", "c2", 0.3)):
        agent.links.matrix.observe_delay(src, dst, d, 4.0)
    md = status_markdown(agent, 4.0, agent.basis(4.0), stats, loop_hz=31.6)
    assert "to g1 1.50 s · from g1 2.04 s" in md and "consoles c2 0.30 s, c3 -" in md, md
    assert "loop 32 Hz" in md


def test_a_scripted_console_plays_its_script_and_is_only_watched() -> None:
    """``scripted=True``: the agent sends what the scripted client's agent sends, tick
    for tick; the panel offers no commanding controls and names the behaviour."""
    sc = load_scenario(resolve_scenario("default"))
    watched, scripted = human_agent(sc, "c2", scripted=True), build_agent(sc, "c2")
    table = group(sc.schedule().assignments[0], sc.console_ids, sc.object_ids)
    sent: list[list[str]] = [[], []]
    for i, a in enumerate((watched, scripted)):
        sent[i] += [encode(m) for _, m in a.handle(table, "S", 0.0)]
        for t in np.arange(0.0, 20.0, 0.05):
            sent[i] += [f"{d}:{encode(m)}" for d, m in a.on_timer(float(t))]
    assert sent[0] == sent[1] and len(sent[0]) > 100
    ts = np.linspace(0.0, 60.0, 121)
    assert watched.script is not None
    assert np.array_equal(
        watched.script.targets("g1", ts), scripted_intent(sc, "c2").targets("g1", ts)
    )
    view = panel_view(watched, 20.0, ClientStats(), estop=None, loop_hz=32.0,
                      scripted="waypoints")  # fmt: skip
    assert not (view.may_request or view.may_send or view.may_edit or view.may_release)
    assert "scripted operator (waypoints)" in view.status_md


def test_clock_offset_to_a_server_on_this_machine_is_zero_within_its_bound(
    tmp_path: Path,
) -> None:
    """Console and server share this machine's clock: the true offset is 0, so the
    estimate must lie within the sync bound of 0 (and not be session vs monotonic)."""
    server = ServerProcess(HANDOVER, tmp_path / "s.sqlite")
    try:
        client = OperatorClient(server.url, "c1", server.tokens["c1"])

        async def main() -> ClientStats:
            task = asyncio.create_task(client.run())
            for _ in range(600):
                if client.connected and client.stats.wall_offset_s is not None:
                    break
                await asyncio.sleep(0.05)
            client.stop()
            await asyncio.wait_for(task, 20)
            return client.stats

        stats = asyncio.run(main())
    finally:
        server.stop()
    assert stats.wall_offset_s is not None and stats.sync_error_s is not None
    assert abs(stats.wall_offset_s) <= stats.sync_error_s + 1e-3  # 1 ms: clock reads
    assert re.fullmatch(r"[+-]\d+\.\d ms ± \d+\.\d ms", clock_text(stats))
