"""What the ``mmteleop`` commands print to, and in which format."""

from __future__ import annotations

from collections.abc import Mapping
from enum import StrEnum
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console

if TYPE_CHECKING:
    from mmteleop.scenarios.scoring.metrics import RunMetrics

__all__ = ["FormatOption", "OutputFormat", "err", "out", "print_metrics"]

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


def print_metrics(
    metrics: RunMetrics, arrival: Mapping[str, Mapping[str, float | None]], fmt: OutputFormat
) -> None:
    """A run's metrics as tables (with the paper-style arrival error), or json / csv."""
    from mmteleop.scenarios.scoring.metrics_io import metrics_tables, metrics_text

    if fmt is not OutputFormat.table:
        print(metrics_text(metrics, fmt.value))
        return
    for table in metrics_tables(metrics):
        out.print(table)
    line = ", ".join(
        f"{c}: {v['E_arrival_abs_mdeg']:.2f}" for c, v in arrival.items()
        if v["E_arrival_abs_mdeg"] is not None
    )  # fmt: skip
    out.print(f"paper-style |E| at measurement arrival \\[mdeg]: {line or '-'}")
