"""The warm-up runs every code path a session will (scenarios/virtual/warmup.py)."""

from __future__ import annotations

import pytest

from mmteleop.scenarios.schema.config import builtin_scenarios, load_scenario
from mmteleop.scenarios.virtual.runner import VirtualRun
from mmteleop.scenarios.virtual.warmup import warm_up_seconds


@pytest.mark.parametrize("name", ["default", "paper/group1"])
def test_the_warm_up_lasts_until_commands_have_executed_on_every_arm(name: str) -> None:
    """Planning, fusion, the executor and the predictor over a schedule compile on first
    use: a warm-up that ends before the first commands execute leaves that compiling
    for the live session (a 3 s warm-up of the default scenario, whose loops are 3-6 s,
    did, and a fresh machine's consoles stalled 10 s after connecting)."""
    sc = load_scenario(builtin_scenarios()[name])
    run = VirtualRun(sc, duration_s=warm_up_seconds(sc))
    run.run()
    for g, r in run.remotes.items():
        assert r.accepted > 0, g  # setpoints executed on the arm
    for c in sc.console_ids:
        assert run.consoles[c].counts.sent > 0, c  # every console planned and sent
