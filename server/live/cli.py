"""The live commands behind ``mmteleop server``, ``mmteleop scripted`` and ``mmteleop export``."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path

import uvicorn
from pydantic import ValidationError

from console.client import ClientStats, ScriptedClient
from mmteleop.errors import ConfigError, MMTeleopError
from mmteleop.ownership import parent_fd, watch_parent
from server.live.app import create_app
from server.live.door import door_protocol, limits_of
from server.live.settings import Settings


def run_server(scenario: str, host: str, port: int, log: Path, *, emulate: bool = True,
               lease_s: float | None = None, foxglove_port: int | None = None,
               foxglove_host: str = "127.0.0.1") -> None:  # fmt: skip
    """Serve ``scenario`` until interrupted (and stream it to Foxglove on ``foxglove_port``).

    Started by ``mmteleop up`` (a parent pipe in ``MMTELEOP_PARENT_FD``), it also stops
    as on SIGTERM when ``up`` is gone, however ``up`` ended (:mod:`mmteleop.ownership`).
    """
    try:
        watched = parent_fd()
    except ValueError as err:
        raise ConfigError(str(err)) from None
    if watched is not None:
        watch_parent(watched, lambda: os.kill(os.getpid(), signal.SIGTERM))
    try:
        settings = Settings(scenario=scenario, host=host, port=port, log_path=log,
                            emulate_delays=emulate, lease_s=lease_s,
                            foxglove_port=foxglove_port,
                            foxglove_host=foxglove_host)  # fmt: skip
    except ValidationError as err:
        raise ConfigError(settings_error(err)) from None

    def ready(tokens: dict[str, str], resumed: bool, t0: float) -> None:
        what = f"resumed at t = {t0:.3f} s" if resumed else "new session"
        print(f"mmteleop server: {scenario} on http://{host}:{port} ({what}); log {log}",
              file=sys.stderr)  # fmt: skip
        print(f"  API docs http://{host}:{port}/docs; tokens in {settings.resolved_token_file()}",
              file=sys.stderr)  # fmt: skip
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
                 duration_s: float | None) -> int:  # fmt: skip
    """Play one scripted console; prints what it did; returns an exit code.

    SIGINT and SIGTERM stop the client cleanly (the summary is still printed); a
    second SIGINT interrupts at once.
    """
    client = ScriptedClient(url, operator, token, behaviour=behaviour, duration_s=duration_s)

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
                      "received": dict(stats.received), "errors": len(stats.errors),
                      "notices": stats.notices, "connects": stats.connects,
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
