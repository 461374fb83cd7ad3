"""The live commands behind ``mmteleop server``, ``mmteleop scripted`` and ``mmteleop export``."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import ssl
import sys
from collections.abc import Callable
from pathlib import Path

import uvicorn
from pydantic import ValidationError

from mmteleop.console.app.client import ClientStats, ScriptedClient
from mmteleop.errors import ConfigError, MMTeleopError
from mmteleop.hosts import is_loopback_name
from mmteleop.ownership import parent_fd, watch_parent
from mmteleop.server.live.app import create_app
from mmteleop.server.live.door import door_protocol, limits_of
from mmteleop.server.live.settings import Settings
from mmteleop.tls import Trust


def server_tls(certfile: Path | None, keyfile: Path | None) -> bool:
    """Check the certificate and key (loaded once here, so a bad one is one line)."""
    if certfile is None:
        if keyfile is not None:
            raise ConfigError("--ssl-keyfile needs --ssl-certfile")
        return False
    ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    try:
        ctx.load_cert_chain(str(certfile), str(keyfile) if keyfile else None)
    except (OSError, ssl.SSLError) as err:
        what = f"--ssl-certfile {certfile}" + (f" / --ssl-keyfile {keyfile}" if keyfile else "")
        raise ConfigError(f"{what}: cannot load the certificate and key: {err}") from None
    return True


def check_exposure(host: str, foxglove_host: str | None, tls: bool, allow_insecure: bool) -> None:
    """Binding beyond loopback without TLS needs ``--allow-insecure`` (then a warning).

    Without TLS every token and command crosses the network in clear text. The
    Foxglove stream has no TLS of its own (docs/deployment.md, "TLS"), so a
    non-loopback ``--foxglove-host`` needs the flag too.
    """
    plain = [] if tls or is_loopback_name(host) else [f"the server on {host} (no TLS)"]
    if foxglove_host is not None and not is_loopback_name(foxglove_host):
        plain.append(f"the Foxglove stream on {foxglove_host} (never TLS)")
    if not plain:
        return
    if not allow_insecure:
        raise ConfigError(
            f"refusing to expose {' and '.join(plain)} beyond loopback in clear text: give "
            "--ssl-certfile/--ssl-keyfile, put it behind a TLS proxy on loopback, or pass "
            "--allow-insecure"
        )
    print(f"WARNING: {' and '.join(plain)} reachable beyond loopback in clear text "
          "(--allow-insecure): tokens and commands can be read on the network",
          file=sys.stderr)  # fmt: skip


def run_server(scenario: str, host: str, port: int, log: Path, *, emulate: bool = True,
               lease_s: float | None = None, foxglove_port: int | None = None,
               foxglove_host: str = "127.0.0.1", ssl_certfile: Path | None = None,
               ssl_keyfile: Path | None = None,
               allow_insecure: bool = False) -> None:  # fmt: skip
    """Serve ``scenario`` until interrupted (and stream it to Foxglove on ``foxglove_port``).

    With ``ssl_certfile`` (and ``ssl_keyfile``) it serves HTTPS and WSS through
    uvicorn's own TLS; beyond loopback without TLS it needs ``allow_insecure``
    (:func:`check_exposure`).

    Started by ``mmteleop up`` (a parent pipe in ``MMTELEOP_PARENT_FD``), it also stops
    as on SIGTERM when ``up`` is gone, however ``up`` ended (:mod:`mmteleop.ownership`).
    """
    try:
        watched = parent_fd()
    except ValueError as err:
        raise ConfigError(str(err)) from None
    if watched is not None:
        watch_parent(watched, lambda: os.kill(os.getpid(), signal.SIGTERM))
    tls = server_tls(ssl_certfile, ssl_keyfile)
    check_exposure(host, foxglove_host if foxglove_port is not None else None, tls,
                   allow_insecure)  # fmt: skip
    scheme = "https" if tls else "http"
    shown = f"[{host}]" if ":" in host else host
    try:
        settings = Settings(scenario=scenario, host=host, port=port, log_path=log,
                            emulate_delays=emulate, lease_s=lease_s,
                            foxglove_port=foxglove_port,
                            foxglove_host=foxglove_host)  # fmt: skip
    except ValidationError as err:
        raise ConfigError(settings_error(err)) from None

    def ready(tokens: dict[str, str], resumed: bool, t0: float) -> None:
        what = f"resumed at t = {t0:.3f} s" if resumed else "new session"
        print(f"mmteleop server: {scenario} on {scheme}://{shown}:{port} ({what}); log {log}",
              file=sys.stderr)  # fmt: skip
        print(f"  API docs {scheme}://{shown}:{port}/docs; "
              f"tokens in {settings.resolved_token_file()}", file=sys.stderr)  # fmt: skip
        if foxglove_port is not None:
            print(f"  Foxglove (read-only): ws://{foxglove_host}:{foxglove_port}", file=sys.stderr)
        for name, tok in tokens.items():
            print(f"  {name}: {tok}", file=sys.stderr)
        sys.stderr.flush()

    app = create_app(settings, on_ready=ready)
    # http: uvicorn's httptools protocol with read deadlines and connection pools (door.py)
    config = uvicorn.Config(app, host=host, port=port, ws_max_size=settings.ws_max_size,
                            http=door_protocol(limits_of(settings)),
                            ws_per_message_deflate=settings.ws_compression,
                            ssl_certfile=str(ssl_certfile) if tls else None,
                            ssl_keyfile=str(ssl_keyfile) if tls and ssl_keyfile else None,
                            log_level="warning", lifespan="on")  # fmt: skip
    uvicorn.Server(config).run()


def settings_error(err: ValidationError) -> str:
    """A one-line message naming each bad setting (the CLI's options) and why."""
    names = {"lease_s": "--lease", "port": "--port", "host": "--host", "log_path": "--log",
             "foxglove_port": "--foxglove", "foxglove_host": "--foxglove-host"}  # fmt: skip
    parts = []
    for e in err.errors(include_url=False):
        key = str(e["loc"][0]) if e["loc"] else "settings"
        parts.append(f"{names.get(key, key)} = {e.get('input')!r}: {e['msg']}")
    return "bad server settings: " + "; ".join(parts)


def resolve_token(operator: str, token: str | None, token_file: Path | None) -> str:
    """The operator's token: ``--token``, ``MMTELEOP_TOKEN``, or from the token file."""
    if token:
        return token
    env = os.environ.get("MMTELEOP_TOKEN")
    if env:
        return env
    if token_file is not None:
        try:
            return str(json.loads(token_file.read_text())[operator]["token"])
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise MMTeleopError(f"no token for {operator} in {token_file}: {err}") from None
    raise MMTeleopError("no token: give --token, --token-file or set MMTELEOP_TOKEN")


def run_scripted(url: str, operator: str, token: str, behaviour: str | None,
                 duration_s: float | None, *, trust: Trust | None = None) -> int:  # fmt: skip
    """Play one scripted console; prints what it did; returns an exit code.

    SIGINT and SIGTERM stop the client cleanly (the summary is still printed); a
    second SIGINT interrupts at once.
    """
    client = ScriptedClient(url, operator, token, behaviour=behaviour, duration_s=duration_s,
                            trust=trust)  # fmt: skip

    async def main() -> ClientStats:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, _stopper(loop, client, sig))
        return await client.run()

    try:
        stats = asyncio.run(main())
    except KeyboardInterrupt:
        stats = client.stats
    print(json.dumps({"console": operator, "sent": dict(stats.sent),
                      "setpoints_sent": stats.setpoints_sent, "acked": stats.acked,
                      "received": dict(stats.received), "errors": stats.error_count,
                      "notices": list(stats.notices), "connects": stats.connects,
                      "reconnect_waits_s": [round(d, 3) for d in stats.reconnect_waits],
                      "warm_up_s": stats.warm_up_s,
                      "offset_s": stats.offset_s}))  # fmt: skip
    return 0


def _stopper(loop: asyncio.AbstractEventLoop, client: ScriptedClient,
             sig: signal.Signals) -> Callable[[], None]:  # fmt: skip
    def handler() -> None:
        if client.stopping:  # the second one: do not wait for a clean stop
            loop.remove_signal_handler(sig)
            raise KeyboardInterrupt
        client.stop()

    return handler
