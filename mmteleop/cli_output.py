"""What the ``mmteleop`` commands print to, and in which format."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated

import typer
from rich.console import Console

__all__ = ["FormatOption", "OutputFormat", "err", "out"]

out = Console()
"""Tables and results (stdout)."""
err = Console(stderr=True)
"""Progress bars and errors (stderr)."""


class OutputFormat(StrEnum):
    """How a command prints its metrics."""

    table = "table"
    json = "json"
    csv = "csv"


FormatOption = Annotated[
    OutputFormat,
    typer.Option("--format", help="table (80 columns), or json / csv on stdout for scripts."),
]
