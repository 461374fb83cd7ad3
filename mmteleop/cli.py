"""The ``mmteleop`` command line: one entry point, ``--help`` on every command."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(
    help="Shared teleoperation of robot arms under large time-varying delays.",
    no_args_is_help=True,
    add_completion=False,
)
if TYPE_CHECKING:
    from rich.progress import Progress

out = Console()
err = Console(stderr=True)


class OutputFormat(StrEnum):
    """How a command prints its metrics."""

    table = "table"
    json = "json"
    csv = "csv"


FormatOption = Annotated[
    OutputFormat,
    typer.Option("--format", help="table (80 columns), or json / csv on stdout for scripts."),
]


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


@app.command()
def up(
    scenario: Annotated[str, typer.Argument(help="Scenario file or shipped name.")] = "default",
    host: Annotated[
        str, typer.Option(help="Bind address of the server (consoles: loopback).")
    ] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Server port (consoles: 8081, 8082, ...).")] = 8000,
    low_poly: Annotated[bool, typer.Option("--low-poly", help="Collision meshes, no shadows.")] = (
        False
    ),
    log: Annotated[Path | None, typer.Option(help="Session log (default out/up/NAME.sqlite).")] = (
        None
    ),
    resume: Annotated[bool, typer.Option(help="Resume the session in --log.")] = False,
    allow_remote_consoles: Annotated[
        bool,
        typer.Option(
            "--allow-remote-consoles",
            help="Bind the consoles on --host too (else loopback): their pages hold the "
            "operators' authority and have no login.",
        ),
    ] = False,
) -> None:
    """Live: server + simulated arm(s) + one browser console per operator; prints the URLs."""
    from console.launch import run_up
    from mmteleop.errors import MMTeleopError

    try:
        raise typer.Exit(run_up(scenario, host=host, port=port, low_poly=low_poly, log=log,
                                resume=resume,
                                allow_remote_consoles=allow_remote_consoles))  # fmt: skip
    except MMTeleopError as err:
        out.print(f"[red]error:[/] {err}")
        raise typer.Exit(2) from None


@app.command()
def console(
    operator: Annotated[str, typer.Option(help="Console id to operate, e.g. c1.")],
    server_url: Annotated[str, typer.Option("--server", help="Server URL.")] = (
        "http://127.0.0.1:8000"
    ),
    token: Annotated[str | None, typer.Option(help="Operator token (or MMTELEOP_TOKEN).")] = None,
    token_file: Annotated[Path | None, typer.Option(help="Token file of the server.")] = None,
    host: Annotated[str, typer.Option(help="Bind address of the console.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Console port (next free one if busy).")] = 8081,
    low_poly: Annotated[bool, typer.Option("--low-poly", help="Collision meshes, no shadows.")] = (
        False
    ),
    allow_remote: Annotated[
        bool,
        typer.Option(
            "--allow-remote",
            help="Allow a non-loopback --host (the page has no login; a warning is printed).",
        ),
    ] = False,
) -> None:
    """One operator's browser console (viser) joining a server elsewhere."""
    from console.launch import run_one_console
    from mmteleop.errors import MMTeleopError
    from server.live.cli import resolve_token

    try:
        tok = resolve_token(operator, token, token_file)
        raise typer.Exit(run_one_console(server_url, operator, tok, host=host, port=port,
                                         low_poly=low_poly,
                                         allow_remote=allow_remote))  # fmt: skip
    except MMTeleopError as err:
        out.print(f"[red]error:[/] {err}")
        raise typer.Exit(2) from None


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


@app.command()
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
    fmt: FormatOption = OutputFormat.table,
) -> None:
    """Reproduce the paper's Tables 1-2 side by side with it, plus figures and sweeps."""
    from mmteleop.errors import MMTeleopError
    from scenarios.executors import make_executor
    from scenarios.report import run_report
    from scenarios.report_config import ReportConfig

    try:
        config = (ReportConfig.quick() if quick else ReportConfig.full()).with_durations(
            duration, sweep_duration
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
        print(_rows_text(rows, fmt))
        return
    out.print(_summary_table(rows))
    out.print(
        f"wrote {result.report_path} ({len(result.files)} files, {len(result.outcomes)} runs) "
        f"in {result.wall_s:.1f} s"
    )


def _rows_text(rows: list[dict[str, object]], fmt: OutputFormat) -> str:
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


def _summary_table(rows: list[dict[str, object]]) -> Table:
    from rich import box

    def f(v: object, d: int = 2) -> str:
        return "-" if v is None else f"{v:.{d}f}" if isinstance(v, float) else str(v)

    t = Table(title="the paper's groups: our errors [mdeg]", box=box.SIMPLE_HEAD)
    for name in ("group", "console", "R", "|E|", "worst period", "E_p", "late", "paper E"):
        t.add_column(name, justify="left" if name in ("group", "console") else "right")
    for r in rows:
        who = str(r["console"]) + ("" if r["shares"] else " (no sharing)")
        t.add_row(str(r["group"]), who, f(r["R"], 3), f(r["E_abs_mdeg"]), f(r["E_ma_max_mdeg"]),
                  f(r["E_p_mdeg"], 1), f(r["late"]), f(r["E_paper_mdeg"]))  # fmt: skip
    return t


@app.command()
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
    """Run a scenario in virtual time; print and write its metrics (DESIGN's metrics.json)."""
    from rich.progress import Progress

    from mmteleop.errors import MMTeleopError
    from scenarios.config import load_scenario, resolve_scenario
    from scenarios.metrics_io import metrics_tables, metrics_text
    from scenarios.simulate import simulate as run_simulation

    try:
        sc = load_scenario(resolve_scenario(scenario))
    except MMTeleopError as exc:
        err.print(f"[red]error:[/] {exc}")
        raise typer.Exit(2) from None
    total = duration if duration is not None else sc.duration_s
    with Progress(console=err, transient=True) as bar:
        task = bar.add_task(f"{sc.name} (virtual s)", total=total)
        result = run_simulation(sc, duration_s=duration, seed=seed, out=out_dir, mcap=mcap,
                                progress=lambda t: bar.update(task, completed=t))  # fmt: skip
    if fmt is not OutputFormat.table:
        print(metrics_text(result.metrics, fmt.value))
        return
    for table in metrics_tables(result.metrics):
        out.print(table)
    arrival = ", ".join(
        f"{c}: {v['E_arrival_abs_mdeg']:.2f}" for c, v in result.arrival.items()
        if v["E_arrival_abs_mdeg"] is not None
    )  # fmt: skip
    out.print(f"paper-style |E| at measurement arrival \\[mdeg]: {arrival or '-'}")
    if result.audit is not None:
        bad = sum(c.mismatches for c in result.audit.consoles)
        out.print(f"consistency oracle: {bad} mismatched ticks; error budget: "
                  f"mmteleop explain {out_dir}")  # fmt: skip
    out.print(f"{result.stats.events} events in {result.stats.wall_s:.1f} s wall; wrote "
              + ", ".join(str(f) for f in result.files))  # fmt: skip


@app.command()
def explain(
    run_dir: Annotated[Path, typer.Argument(help="Folder of a `simulate` run (its audit.json).")],
) -> None:
    """Attribute each console's prediction error to its causes (the error budget):
    unknown ticks, late or refused commands, stale shared intent, sub-task switch
    transients, model mismatch plus noise."""
    from mmteleop.errors import MMTeleopError
    from scenarios.audit_io import budget_table, load_audit

    try:
        audit = load_audit(run_dir)
    except MMTeleopError as exc:
        out.print(f"[red]error:[/] {exc}")
        raise typer.Exit(2) from None
    for c in audit.consoles:
        out.print(budget_table(audit, c))


@app.command()
def server(
    scenario: Annotated[str, typer.Argument(help="Scenario file or shipped name.")] = "default",
    host: Annotated[str, typer.Option(help="Bind address (loopback by default).")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port.")] = 8000,
    log: Annotated[Path, typer.Option(help="Session log (resumed if it exists).")] = Path(
        "session.sqlite"
    ),
    emulate: Annotated[bool, typer.Option(help="Apply the scenario's link delays.")] = True,
    lease: Annotated[float | None, typer.Option(help="Permission lease (s).")] = None,
) -> None:
    """Live mediation server + simulated arm(s); GET /health answers without a token."""
    from mmteleop.errors import MMTeleopError
    from server.live.cli import run_server

    try:
        run_server(scenario, host, port, log, emulate=emulate, lease_s=lease)
    except MMTeleopError as err:
        out.print(f"[red]error:[/] {err}")
        raise typer.Exit(2) from None


@app.command()
def scripted(
    operator: Annotated[str, typer.Option(help="Console id to play, e.g. c2.")],
    server_url: Annotated[str, typer.Option("--server", help="Server URL.")] = (
        "http://127.0.0.1:8000"
    ),
    behaviour: Annotated[str | None, typer.Option(help="Behaviour (default: scenario's).")] = None,
    token: Annotated[str | None, typer.Option(help="Operator token (or MMTELEOP_TOKEN).")] = None,
    token_file: Annotated[Path | None, typer.Option(help="Token file of the server.")] = None,
    duration: Annotated[float | None, typer.Option(help="Stop at this session time (s).")] = None,
) -> None:
    """Headless scripted operator over the network (same behaviours as in virtual time)."""
    from server.live.cli import resolve_token, run_scripted

    tok = resolve_token(operator, token, token_file)
    raise typer.Exit(run_scripted(server_url, operator, tok, behaviour, duration))


@app.command()
def export(
    log: Annotated[Path, typer.Argument(help="Session log (SQLite).")],
    format: Annotated[str, typer.Option(help="csv or parquet.")] = "csv",
    out_dir: Annotated[Path | None, typer.Option("--out", help="Folder (default: beside log).")] = (
        None
    ),
) -> None:
    """Export a session log: events and state samples as CSV or Parquet."""
    from server.live.export import export_log

    for path in export_log(log, format, out_dir):
        out.print(str(path))


@app.command()
def score(
    log: Annotated[Path, typer.Argument(help="Session log (SQLite) of a live session.")],
    scenario: Annotated[
        str | None,
        typer.Option(help="Scenario file (default: the shipped scenario the log names)."),
    ] = None,
    out_dir: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Where metrics.json, metrics.csv, errors.csv go "
            "(default: LOG_STEM.score beside the log).",
        ),
    ] = None,
    period: Annotated[float, typer.Option(help="Scoring grid (s).")] = 0.25,
    warmup: Annotated[float, typer.Option(help="Leave out the first seconds.")] = 0.0,
    fmt: FormatOption = OutputFormat.table,
) -> None:
    """Score a live session from its log: each console's prediction replayed from what it
    received, against the measured states (sensor noise included); prints the metrics."""
    from mmteleop.errors import MMTeleopError
    from scenarios.live_score import replay_log, write_score
    from scenarios.metrics_io import metrics_tables, metrics_text

    try:
        result = replay_log(log, scenario, record_period_s=period, warmup_s=warmup)
    except MMTeleopError as exc:
        err.print(f"[red]error:[/] {exc}")
        raise typer.Exit(2) from None
    folder = (
        out_dir
        if out_dir is not None
        else log.with_name(log.name.removesuffix(".sqlite") + ".score")
    )
    if fmt is not OutputFormat.table:
        write_score(result, folder)
        print(metrics_text(result.metrics, fmt.value))
        return
    for table in metrics_tables(result.metrics):
        out.print(table)
    arrival = ", ".join(
        f"{c}: {v['E_arrival_abs_mdeg']:.2f}" for c, v in result.arrival.items()
        if v["E_arrival_abs_mdeg"] is not None
    )  # fmt: skip
    out.print(f"paper-style |E| at measurement arrival \\[mdeg]: {arrival or '-'}")
    for note in result.notes:
        out.print(f"note: {note}")
    files = write_score(result, folder)
    out.print("wrote " + ", ".join(str(f) for f in files))


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
