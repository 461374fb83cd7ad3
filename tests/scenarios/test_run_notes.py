"""``simulate`` says why a run sent nothing (windows shorter than the loops)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import cast

from typer.testing import CliRunner

from mmteleop.cli.main import app
from mmteleop.scenarios.report.run_notes import longest_loop_s, no_commands_note
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.scenarios.scoring.metrics import RunMetrics


def test_group4_shortened_to_60_s_says_why_its_table_is_zero(tmp_path: Path) -> None:
    """700 s scaled to 60 s: 20 s windows; c3's loop is 11 + 15.5 s (group4.toml)."""
    res = CliRunner().invoke(
        app,
        ["simulate", "paper/group4", "--duration", "60", "--out", str(tmp_path)],
        env={"COLUMNS": "200"},
    )
    assert res.exit_code == 0, res.output
    assert "0 / 0" in res.output  # late / sent: nothing was sent
    assert "no console sent a command" in res.output
    assert "shortest here is 20.0 s" in res.output and "up to 26.5 s, c3" in res.output


def test_no_note_when_a_console_sent() -> None:
    sc = load_scenario(resolve_scenario("paper/group4"))
    assert longest_loop_s(sc) == ("c3", 26.5)
    sent = cast(
        RunMetrics, SimpleNamespace(consoles=[SimpleNamespace(sent=0), SimpleNamespace(sent=4)])
    )
    assert no_commands_note(sc, sent) is None
    idle = cast(RunMetrics, SimpleNamespace(consoles=[SimpleNamespace(sent=0)]))
    assert no_commands_note(sc, idle) is not None
