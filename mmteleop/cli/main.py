"""The ``mmteleop`` command line: one entry point, ``--help`` on every command.

The commands live by concern in :mod:`mmteleop.cli.live` (server, consoles, session
logs) and :mod:`mmteleop.cli.runs` (virtual-time runs and the report); this module
makes them one app.
"""

from __future__ import annotations

import inspect

import typer
from rich.table import Table

from mmteleop.cli.live import console, export, score, scripted, server, token_app, up
from mmteleop.cli.output import out
from mmteleop.cli.runs import explain, report, simulate

app = typer.Typer(
    help="Shared teleoperation of robot arms under large time-varying delays.",
    no_args_is_help=True,
    add_completion=False,
)


@app.callback()
def _root() -> None:
    """Shared teleoperation of robot arms under large time-varying delays."""


@app.command()
def arms() -> None:
    """List the selectable arms with their joints and limits."""
    from mmteleop.robot_model.arms import available_arms
    from mmteleop.robot_model.model import load_arm

    table = Table("arm", "joints", "effort limits [N m]", "velocity limits [rad/s]")
    for name in available_arms():
        arm = load_arm(name)
        table.add_row(
            name,
            str(arm.nq),
            " ".join(f"{x:g}" for x in arm.limits.effort),
            " ".join(f"{x:g}" for x in arm.limits.velocity),
        )
    out.print(table)


def help_text(doc: str | None) -> str | None:
    """A docstring as help text: each paragraph one line, so the line breaks of the
    source do not show in ``--help`` (rich keeps them) or the command list."""
    if not doc:
        return None
    paragraphs = inspect.cleandoc(doc).split("\n\n")
    return "\n\n".join(" ".join(par.split()) for par in paragraphs)


for _command in (up, console, report, simulate, explain, server, scripted, export, score):
    app.command(help=help_text(_command.__doc__))(_command)
app.add_typer(token_app, name="token")


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
