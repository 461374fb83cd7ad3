"""The live commands of ``mmteleop``: server, consoles, scripted operators, and what
to do with a session log afterwards (export, score)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mmteleop.cli.output import FormatOption, OutputFormat, err, out, print_metrics

__all__ = ["console", "export", "score", "scripted", "server", "token_app", "up"]

LowPolyOption = Annotated[
    bool,
    typer.Option(
        "--low-poly/--full-meshes",
        help="Low-poly scene (coarse collision meshes, no shadows; the default: a "
        "browser without a GPU answers clicks at once) or the full visual meshes.",
    ),
]
CaFileOption = Annotated[
    Path | None,
    typer.Option("--ca-file", help="Trust only this CA bundle for an https:// server "
                 "(else the system's trust store; or MMTELEOP_CA_FILE)."),
]  # fmt: skip
PinOption = Annotated[
    str | None,
    typer.Option("--pin-sha256", help="Accept only the server certificate with this SHA-256 "
                 "fingerprint (hex; or MMTELEOP_PIN_SHA256)."),
]  # fmt: skip


def up(
    scenario: Annotated[str, typer.Argument(help="Scenario file or shipped name.")] = "default",
    host: Annotated[
        str, typer.Option(help="Bind address of the server (consoles: loopback).")
    ] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Server port (consoles: 8081, 8082, ...).")] = 8000,
    low_poly: LowPolyOption = True,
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
    scripted: Annotated[
        str | None,
        typer.Option(
            help="Consoles the scenario's scripted behaviours operate, e.g. c2,c3 (their "
            "pages stay open to watch); the others wait for a person.",
        ),
    ] = None,
    loop: Annotated[
        bool,
        typer.Option(
            "--loop",
            help="Repeat the scenario's sub-tasks every duration_s without end (the "
            "demo runs until Ctrl-C; scripts/up passes it). Without it the session "
            "ends at the scenario's duration_s.",
        ),
    ] = False,
    ssl_certfile: Annotated[
        Path | None,
        typer.Option(help="Serve HTTPS/WSS with this certificate (PEM, chain); the consoles "
                     "join over wss:// and verify it."),
    ] = None,
    ssl_keyfile: Annotated[
        Path | None, typer.Option(help="The certificate's private key (PEM).")
    ] = None,
    ca_file: CaFileOption = None,
    pin_sha256: PinOption = None,
    server_name: Annotated[
        str | None,
        typer.Option(help="The server's host name as on its certificate, used by the "
                     "consoles and the printed URLs (default: --host)."),
    ] = None,
) -> None:
    """Live: server + simulated arm(s) + one browser console per operator; prints the URLs."""
    from mmteleop.cli.launch import run_up
    from mmteleop.errors import MMTeleopError
    from mmteleop.tls import Trust

    try:
        trust = Trust.of(ca_file, pin_sha256)
        raise typer.Exit(run_up(scenario, host=host, port=port, low_poly=low_poly, log=log,
                                resume=resume, scripted=scripted, loop=loop,
                                allow_remote_consoles=allow_remote_consoles,
                                ssl_certfile=ssl_certfile, ssl_keyfile=ssl_keyfile,
                                trust=trust, server_name=server_name))  # fmt: skip
    except MMTeleopError as err:
        out.print(f"[red]error:[/] {err}", soft_wrap=True)
        raise typer.Exit(2) from None


def console(
    operator: Annotated[str, typer.Option(help="Console id to operate, e.g. c1.")],
    server_url: Annotated[str, typer.Option("--server", help="Server URL.")] = (
        "http://127.0.0.1:8000"
    ),
    token: Annotated[str | None, typer.Option(help="Operator token (or MMTELEOP_TOKEN).")] = None,
    token_file: Annotated[Path | None, typer.Option(help="Token file of the server.")] = None,
    host: Annotated[str, typer.Option(help="Bind address of the console.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Console port (next free one if busy).")] = 8081,
    low_poly: LowPolyOption = True,
    allow_remote: Annotated[
        bool,
        typer.Option(
            "--allow-remote",
            help="Allow a non-loopback --host (the page's key travels in clear over HTTP; "
            "a warning is printed).",
        ),
    ] = False,
    console_origin: Annotated[
        list[str] | None,
        typer.Option(
            "--console-origin",
            help="Also allow the page from this origin or host[:port], e.g. a proxy's "
            "https://console.example.org (repeatable; also MMTELEOP_CONSOLE_ORIGINS).",
        ),
    ] = None,
    ca_file: CaFileOption = None,
    pin_sha256: PinOption = None,
) -> None:
    """One operator's browser console (viser) joining a server elsewhere."""
    import os

    from mmteleop.cli.launch import run_one_console
    from mmteleop.cli.serve import resolve_token
    from mmteleop.errors import MMTeleopError
    from mmteleop.tls import CA_ENV, PIN_ENV, Trust

    try:
        trust = Trust.of(ca_file, pin_sha256)
        trust.for_url(server_url)  # refuse a CA or pin for a plain-text URL now
        for var, value in ((CA_ENV, trust.ca_file), (PIN_ENV, trust.pin_sha256)):
            if value is not None:  # the console's clients read their trust from here
                os.environ[var] = str(value)
        tok = resolve_token(operator, token, token_file)
        raise typer.Exit(run_one_console(server_url, operator, tok, host=host, port=port,
                                         low_poly=low_poly, allow_remote=allow_remote,
                                         allowed_origins=tuple(console_origin or ())))  # fmt: skip
    except MMTeleopError as err:
        out.print(f"[red]error:[/] {err}", soft_wrap=True)
        raise typer.Exit(2) from None


def server(
    scenario: Annotated[str, typer.Argument(help="Scenario file or shipped name.")] = "default",
    host: Annotated[str, typer.Option(help="Bind address (loopback by default).")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port.")] = 8000,
    log: Annotated[Path, typer.Option(help="Session log (resumed if it exists).")] = Path(
        "session.sqlite"
    ),
    emulate: Annotated[bool, typer.Option(help="Apply the scenario's link delays.")] = True,
    lease: Annotated[float | None, typer.Option(help="Permission lease (s).")] = None,
    foxglove: Annotated[
        int | None,
        typer.Option(help="Also serve the session live to Foxglove (read-only) on this port."),
    ] = None,
    foxglove_host: Annotated[
        str, typer.Option(help="Bind address of the Foxglove stream (loopback by default).")
    ] = "127.0.0.1",
    ssl_certfile: Annotated[
        Path | None, typer.Option(help="Serve HTTPS/WSS with this certificate (PEM, chain).")
    ] = None,
    ssl_keyfile: Annotated[
        Path | None, typer.Option(help="The certificate's private key (PEM).")
    ] = None,
    allow_insecure: Annotated[
        bool,
        typer.Option(
            "--allow-insecure",
            help="Allow a non-loopback --host without TLS, or a non-loopback --foxglove-host "
            "(tokens and commands in clear text; a warning is printed).",
        ),
    ] = False,
) -> None:
    """Live mediation server + simulated arm(s); GET /health answers without a token."""
    from mmteleop.cli.serve import run_server
    from mmteleop.errors import MMTeleopError

    try:
        run_server(scenario, host, port, log, emulate=emulate, lease_s=lease,
                   foxglove_port=foxglove, foxglove_host=foxglove_host,
                   ssl_certfile=ssl_certfile, ssl_keyfile=ssl_keyfile,
                   allow_insecure=allow_insecure)  # fmt: skip
    except MMTeleopError as err:
        out.print(f"[red]error:[/] {err}", soft_wrap=True)
        raise typer.Exit(2) from None


def scripted(
    operator: Annotated[str, typer.Option(help="Console id to play, e.g. c2.")],
    server_url: Annotated[str, typer.Option("--server", help="Server URL.")] = (
        "http://127.0.0.1:8000"
    ),
    behaviour: Annotated[str | None, typer.Option(help="Behaviour (default: scenario's).")] = None,
    token: Annotated[str | None, typer.Option(help="Operator token (or MMTELEOP_TOKEN).")] = None,
    token_file: Annotated[Path | None, typer.Option(help="Token file of the server.")] = None,
    duration: Annotated[float | None, typer.Option(help="Stop at this session time (s).")] = None,
    ca_file: CaFileOption = None,
    pin_sha256: PinOption = None,
) -> None:
    """Headless scripted operator over the network (same behaviours as in virtual time)."""
    from mmteleop.cli.serve import resolve_token, run_scripted
    from mmteleop.errors import MMTeleopError
    from mmteleop.tls import Trust

    try:
        trust = Trust.of(ca_file, pin_sha256)
        tok = resolve_token(operator, token, token_file)
        code = run_scripted(server_url, operator, tok, behaviour, duration, trust=trust)
    except MMTeleopError as exc:  # refused (token, protocol version, certificate): one line
        err.print(f"[red]error:[/] {exc}", soft_wrap=True)
        raise typer.Exit(2) from None
    raise typer.Exit(code)


def export(
    log: Annotated[Path, typer.Argument(help="Session log (SQLite).")],
    format: Annotated[str, typer.Option(help="csv, parquet or mcap (Foxglove).")] = "csv",
    out_dir: Annotated[Path | None, typer.Option("--out", help="Folder (default: beside log).")] = (
        None
    ),
    scenario: Annotated[
        str | None,
        typer.Option(help="mcap: scenario file (default: the one the log stores)."),
    ] = None,
) -> None:
    """Export a session log as CSV, Parquet or one Foxglove MCAP file.

    CSV and Parquet hold the events and state samples; MCAP holds the session (arms,
    replayed ghosts, commands, permissions, delays)."""
    from mmteleop.errors import MMTeleopError

    try:
        if format == "mcap":
            from mmteleop.scenarios.recording.live_recording import write_log_mcap

            folder = out_dir if out_dir is not None else log.parent
            path = folder / (log.name.removesuffix(".sqlite") + ".mcap")
            summary = write_log_mcap(log, path, scenario)
            out.print(str(summary.path))
            out.print(f"{len(summary.counts)} topics, {sum(summary.counts.values())} messages")
            return
        from mmteleop.server.live.export import export_log

        for path in export_log(log, format, out_dir):
            out.print(str(path))
    except MMTeleopError as exc:
        err.print(f"[red]error:[/] {exc}")
        raise typer.Exit(2) from None


def score(
    log: Annotated[Path, typer.Argument(help="Session log (SQLite) of a live session.")],
    scenario: Annotated[
        str | None,
        typer.Option(help="Scenario file (default: the one the log stores)."),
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
    mcap: Annotated[
        Path | None,
        typer.Option(help="Also write the session as a Foxglove MCAP file (ghosts on the grid)."),
    ] = None,
) -> None:
    """Score a live session from its log and print the metrics.

    Each console's prediction is replayed from what it received and scored against the
    measured states (sensor noise included)."""
    from mmteleop.errors import MMTeleopError
    from mmteleop.scenarios.scoring.live_score import replay_log, write_score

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
    if mcap is not None:
        from mmteleop.scenarios.recording.live_recording import write_log_mcap

        try:
            write_log_mcap(log, mcap, replay=result)
        except MMTeleopError as exc:
            err.print(f"[red]error:[/] {exc}")
            raise typer.Exit(2) from None
        err.print(f"wrote {mcap}")
    print_metrics(result.metrics, result.arrival, fmt)
    if fmt is not OutputFormat.table:
        write_score(result, folder)
        return
    for note in result.notes:
        out.print(f"note: {note}")
    files = write_score(result, folder)
    out.print("wrote " + ", ".join(str(f) for f in files))


token_app = typer.Typer(
    help="Revoke or reissue a party's token while the session runs (a supervisor's token).",
    no_args_is_help=True,
)


def _token_action(action: str, name: str, server_url: str, token: str | None,
                  token_file: Path | None, supervisor: str, ca_file: Path | None,
                  pin: str | None) -> None:  # fmt: skip
    import json

    import httpx

    from mmteleop.cli.serve import resolve_token
    from mmteleop.errors import MMTeleopError
    from mmteleop.tls import Trust, tls_failure

    try:
        tok = resolve_token(supervisor, token, token_file)
        verify = Trust.of(ca_file, pin).for_url(server_url)
        try:
            r = httpx.post(f"{server_url.rstrip('/')}/tokens/{name}/{action}",
                           headers={"Authorization": f"Bearer {tok}"}, timeout=10.0,
                           verify=verify if verify is not None else True)  # fmt: skip
        except httpx.HTTPError as exc:
            why = tls_failure(exc) or f"{type(exc).__name__}: {exc}"
            raise MMTeleopError(f"{server_url}: {why}") from None
        if r.status_code != 200:
            try:
                detail = r.json().get("detail", r.text)
            except ValueError:
                detail = r.text
            raise MMTeleopError(f"{server_url} refused: {r.status_code} {detail}")
    except MMTeleopError as exc:
        err.print(f"[red]error:[/] {exc}", soft_wrap=True)
        raise typer.Exit(2) from None
    print(json.dumps(r.json()))


TokenServerOption = Annotated[str, typer.Option("--server", help="Server URL.")]
SupervisorTokenOption = Annotated[
    str | None, typer.Option("--token", help="Supervisor token (or MMTELEOP_TOKEN).")
]
TokenFileOption = Annotated[Path | None, typer.Option(help="Token file of the server.")]
SupervisorNameOption = Annotated[
    str, typer.Option("--as", help="Supervisor name in the token file.")
]


def _token_command(action: str, summary: str) -> None:
    """Register ``mmteleop token ACTION`` (both actions take the same options)."""

    def command(
        name: Annotated[str, typer.Argument(help="The party, e.g. c2.")],
        server_url: TokenServerOption = "http://127.0.0.1:8000",
        token: SupervisorTokenOption = None,
        token_file: TokenFileOption = None,
        supervisor: SupervisorNameOption = "supervisor",
        ca_file: CaFileOption = None,
        pin_sha256: PinOption = None,
    ) -> None:
        _token_action(action, name, server_url, token, token_file, supervisor, ca_file,
                      pin_sha256)  # fmt: skip

    command.__doc__ = summary
    token_app.command(action)(command)


_token_command("revoke", "The token is refused from now on and the party's sockets close.")
_token_command("reissue", "A new token for the party (printed once as JSON); the old one is "
               "revoked.")  # fmt: skip
