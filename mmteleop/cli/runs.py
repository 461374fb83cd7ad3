"""The virtual-time commands of ``mmteleop``: simulate a scenario, explain its error,
reproduce the paper's report."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

from mmteleop.cli.output import FormatOption, OutputFormat, err, out, print_metrics

if TYPE_CHECKING:
    from collections.abc import Sequence

    from rich.progress import Progress

    from mmteleop.scenarios.report.findings import Finding

__all__ = ["explain", "findings_text", "report", "rows_text", "simulate", "summary_table"]

_REPORT_DIR = Path("report")


def _run_progress() -> Progress:
    """A progress bar of runs: done of total, elapsed, and the time left."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
        console=err,
    )


def report(
    out_dir: Annotated[
        Path, typer.Option("--out", help="Folder of report.md, CSVs, PNGs.")
    ] = _REPORT_DIR,
    duration: float | None = typer.Option(
        None, help="Length of each paper run in s (default: the files' 700 s; --quick: 120 s)."
    ),
    sweep_duration: float | None = typer.Option(
        None, help="Length of each sweep run in s (default 300 s; --quick: 60 s)."
    ),
    workers: int | None = typer.Option(
        None, help="Worker processes (local) or Ray CPUs (default: all cores)."
    ),
    executor: str = typer.Option("local", help="Where runs execute: local, serial or ray."),
    ray_address: str | None = typer.Option(None, help="Ray cluster address (default: local Ray)."),
    quick: bool = typer.Option(False, "--quick", help="Short runs, small sweeps (~2 min)."),
    mujoco: bool = typer.Option(
        True, help="Also run each paper group on a MuJoCo arm (table_plants.csv; 7 more runs)."
    ),
    real_links: bool = typer.Option(
        True,
        help="Also run the section 'Real links' (loss sweep on the default scenario and "
        "groups 1-5, outages; --quick: 5 % and 10 % loss only).",
    ),
    fmt: FormatOption = OutputFormat.table,
) -> None:
    """Reproduce the paper's Tables 1-2 side by side with it, plus figures and sweeps."""
    from mmteleop.errors import MMTeleopError
    from mmteleop.scenarios.report.executors import make_executor
    from mmteleop.scenarios.report.report import run_report
    from mmteleop.scenarios.report.report_config import ReportConfig

    try:
        config = replace(
            (ReportConfig.quick() if quick else ReportConfig.full()).with_durations(
                duration, sweep_duration
            ),
            plants=mujoco,
            real_links=real_links,
        )
        ex = make_executor(executor, workers, ray_address=ray_address)
        out.print(f"running the report ({config.mode}) on the {ex.name} executor ...")
        with _run_progress() as bar:
            task = bar.add_task("runs", total=None)

            def tick(done: int, total: int, label: str) -> None:
                bar.update(task, completed=done, total=total, description=f"runs ({label})")

            result = run_report(config, out_dir, ex, progress=tick)
    except MMTeleopError as err:
        out.print(f"[red]error:[/] {err}")
        raise typer.Exit(2) from None
    rows = result.summary_rows()
    if fmt is not OutputFormat.table:
        print(rows_text(rows, fmt))
        return
    out.print(summary_table(rows))
    for line in findings_text(result.findings):
        out.print(line, markup=False)
    out.print(
        f"wrote {result.report_path} ({len(result.files)} files, {len(result.outcomes)} runs) "
        f"in {result.wall_s:.1f} s"
    )


def rows_text(rows: list[dict[str, object]], fmt: OutputFormat) -> str:
    """The summary rows as JSON or CSV text."""
    import csv
    import io
    import json

    if fmt is OutputFormat.json:
        return json.dumps(rows, indent=2, allow_nan=False)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]) if rows else [])
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue().rstrip("\n")


def summary_table(rows: list[dict[str, object]]) -> Table:
    """The report's summary in the terminal: units in every header; our |E| (mean
    absolute) beside the paper's E, which is signed (its Tables 1-2)."""
    from rich import box

    def f(v: object, d: int = 2) -> str:
        return "-" if v is None else f"{v:.{d}f}" if isinstance(v, float) else str(v)

    t = Table(
        title="the paper's groups: our errors beside the paper's [mdeg = 1e-3 deg]",
        caption="|E|: our mean absolute error; worst period: the largest of the three "
        "periods' |E|; E_p: our peak; late: commands the arm refused as late plus auxiliary "
        "commands that reached the primary after it had sent their tick; "
        "paper E: the paper's mean error, signed (compare magnitudes only)",
        box=box.SIMPLE_HEAD,
    )
    heads = ("group", "console", "R [-]", "|E| [mdeg]", "worst period |E| [mdeg]",
             "E_p [mdeg]", "late [commands]", "paper E, signed [mdeg]")  # fmt: skip
    for name in heads:
        t.add_column(name, justify="left" if name in ("group", "console") else "right")
    for r in rows:
        who = str(r["console"]) + ("" if r["shares"] else " (no sharing)")
        t.add_row(str(r["group"]), who, f(r["R"], 3), f(r["E_abs_mdeg"]), f(r["E_ma_max_mdeg"]),
                  f(r["E_p_mdeg"], 1), f(r["late"]), f(r["E_paper_mdeg"]))  # fmt: skip
    return t


def findings_text(findings: Sequence[Finding]) -> list[str]:
    """The paper's findings and our verdicts, one line each (report.md has the evidence)."""
    return [f"finding {k}: {fnd.claim} -> {fnd.verdict}" for k, fnd in enumerate(findings, 1)]


def simulate(
    scenario: Annotated[
        str, typer.Argument(help="Scenario file, or a shipped name like 'paper/group4'.")
    ],
    duration: Annotated[
        float | None,
        typer.Option(help="Shorten the run to this many virtual seconds (windows scale)."),
    ] = None,
    seed: Annotated[int | None, typer.Option(help="Override the scenario's seed.")] = None,
    out_dir: Annotated[
        Path,
        typer.Option(
            "--out", help="Where metrics.json/.csv, errors.csv, trace.npz, audit.json go."
        ),
    ] = Path("out/simulate"),
    fmt: FormatOption = OutputFormat.table,
    mcap: Annotated[
        Path | None, typer.Option(help="Also write the run as a Foxglove recording (.mcap).")
    ] = None,
) -> None:
    """Run a scenario in virtual time; print and write its metrics (metrics.json)."""
    from rich.progress import Progress

    from mmteleop.errors import MMTeleopError
    from mmteleop.scenarios.report.simulate import simulate as run_simulation
    from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario

    try:
        sc = load_scenario(resolve_scenario(scenario))
    except MMTeleopError as exc:
        err.print(f"[red]error:[/] {exc}")
        raise typer.Exit(2) from None
    total = duration if duration is not None else sc.duration_s
    try:
        with Progress(console=err, transient=True) as bar:
            task = bar.add_task(f"{sc.name} (virtual s)", total=total)
            result = run_simulation(sc, duration_s=duration, seed=seed, out=out_dir, mcap=mcap,
                                    progress=lambda t: bar.update(task, completed=t))  # fmt: skip
    except MMTeleopError as exc:  # e.g. a MuJoCo arm's simulation went unstable
        err.print(f"[red]error:[/] {sc.name}: {exc}")
        raise typer.Exit(1) from None
    print_metrics(result.metrics, result.arrival, fmt)
    if fmt is not OutputFormat.table:
        return
    from mmteleop.scenarios.report.run_notes import no_commands_note

    ran = sc.with_duration(duration) if duration is not None else sc
    note = no_commands_note(ran, result.metrics, sc.duration_s if duration is not None else None)
    if note is not None:
        out.print(f"[yellow]note:[/] {note}")
    if result.audit is not None:
        bad = sum(c.mismatches for c in result.audit.consoles)
        out.print(f"consistency oracle: {bad} mismatched ticks; error budget: "
                  f"mmteleop explain {out_dir}")  # fmt: skip
    out.print(f"{result.stats.events} events in {result.stats.wall_s:.1f} s wall; wrote "
              + ", ".join(str(f) for f in result.files))  # fmt: skip


def explain(
    run_dir: Annotated[Path, typer.Argument(help="Folder of a `simulate` run (its audit.json).")],
) -> None:
    """Attribute each console's prediction error to its causes (the error budget).

    The causes: unknown ticks, late or refused commands, stale shared intent, sub-task
    switch transients, model mismatch plus noise."""
    from mmteleop.errors import MMTeleopError
    from mmteleop.scenarios.scoring.audit_io import budget_table, load_audit

    try:
        audit = load_audit(run_dir)
    except MMTeleopError as exc:
        out.print(f"[red]error:[/] {exc}")
        raise typer.Exit(2) from None
    for c in audit.consoles:
        out.print(budget_table(audit, c))
