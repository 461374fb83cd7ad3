"""``--help`` reads as prose: the line breaks of a command's docstring do not show."""

from __future__ import annotations

import inspect

import pytest
from typer.testing import CliRunner

from mmteleop.cli.main import app

COMMANDS = (
    "up",
    "console",
    "report",
    "simulate",
    "explain",
    "server",
    "scripted",
    "export",
    "score",
)
WIDTH = 200  # wider than any paragraph: a break inside one can only come from the source


def _help(*args: str) -> str:
    res = CliRunner().invoke(app, [*args, "--help"], env={"COLUMNS": str(WIDTH)}, color=False)
    assert res.exit_code == 0, res.output
    return res.output


def test_the_command_list_has_one_line_per_command() -> None:
    text = _help()
    panel = text[text.index("Commands") :].splitlines()[1:]
    rows = [ln.strip("│ ").rstrip() for ln in panel if ln.startswith("│")]
    known = {*COMMANDS, "arms", "token"}
    spill = [r for r in rows if r.split()[0] not in known]
    assert not spill, f"a command's summary spans lines: {spill}"


@pytest.mark.parametrize("name", ["explain", "export", "score"])
def test_each_paragraph_of_a_command_help_is_one_line(name: str) -> None:
    """Every paragraph of the docstring appears whole on one line of ``--help``."""
    from mmteleop.cli import main as cli

    doc = inspect.cleandoc(getattr(cli, name).__doc__)
    text = _help(name)
    for par in doc.split("\n\n"):
        flat = " ".join(par.split())
        assert any(flat in line for line in text.splitlines()), f"{flat!r} not on one line"
