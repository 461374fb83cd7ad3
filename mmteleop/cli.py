"""The ``mmteleop`` command line: one entry point, ``--help`` on every command."""

from __future__ import annotations

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(
    help="Shared teleoperation of robot arms under large time-varying delays.",
    no_args_is_help=True,
    add_completion=False,
)
out = Console()


@app.callback()
def _root() -> None:
    """Shared teleoperation of robot arms under large time-varying delays."""


@app.command()
def arms() -> None:
    """List the selectable arms with their joints and limits."""
    from robot_model.arms import available_arms
    from robot_model.model import load_arm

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


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
