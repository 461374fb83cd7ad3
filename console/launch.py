"""``mmteleop up`` and ``mmteleop console``: the whole live system from one command.

``up`` starts the mediation server (with the simulated arms) as a child process
(``mmteleop server``), waits for ``GET /health``, reads the operator tokens from
the server's token file, then runs one :class:`~console.viser_app.ConsoleApp` per
console of the scenario in this process (ports 8081, 8082, ...; viser moves on
when a port is busy, the printed URLs are the real ones). Ctrl-C stops the
consoles, then the server.

``up --scripted c2,c3`` has the scenario's scripted behaviours operate the named
consoles (:func:`parse_scripted` checks the names) while their pages stay open to
watch; the other consoles wait for a person. The overview page's token is a
supervisor's (``MMTELEOP_SUPERVISORS``: it reads everything and may press and
reset an e-stop, never command).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx

from console.viser_app import ConsoleApp, check_bind
from mmteleop.errors import ConfigError, MMTeleopError
from scenarios.config import load_scenario, resolve_scenario

SUPERVISOR = "supervisor"  # the overview page's token: reads, e-stops, never commands
CONSOLE_PORT = 8081


def parse_scripted(
    names: str | list[str] | None, consoles: tuple[str, ...] | list[str]
) -> list[str]:
    """The consoles named in ``--scripted`` (``"c2,c3"``), in the scenario's order.

    Raises:
        ConfigError: a name is not a console of the scenario (all unknown ones named).
    """
    if not names:
        return []
    raw = names.split(",") if isinstance(names, str) else [n for x in names for n in x.split(",")]
    wanted = [n.strip() for n in raw if n.strip()]
    unknown = [n for n in wanted if n not in consoles]
    if unknown:
        raise ConfigError(
            f"--scripted names {', '.join(unknown)}, not consoles of the scenario; "
            f"its consoles: {', '.join(consoles)}"
        )
    return [c for c in consoles if c in wanted]


def wait_healthy(
    url: str, timeout_s: float = 60.0, proc: subprocess.Popen[bytes] | None = None
) -> dict[str, object]:
    """Poll ``GET /health`` until the server answers (or the child died / time is up)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if proc is not None and proc.poll() is not None:
            raise MMTeleopError(f"the server exited with code {proc.returncode}")
        with contextlib.suppress(httpx.HTTPError):
            r = httpx.get(f"{url}/health", timeout=1.0)
            if r.status_code == 200:
                return dict(r.json())
        time.sleep(0.2)
    raise MMTeleopError(f"{url}/health did not answer within {timeout_s:g} s")


def read_tokens(path: Path, timeout_s: float = 10.0) -> dict[str, str]:
    """Party -> token from the server's token file (written when the server is ready)."""
    end = time.monotonic() + timeout_s
    while True:
        try:
            return {k: str(v["token"]) for k, v in json.loads(path.read_text()).items()}
        except (OSError, ValueError, KeyError, TypeError):
            if time.monotonic() > end:
                raise MMTeleopError(f"no token file at {path}") from None
            time.sleep(0.1)


async def run_consoles(
    url: str,
    tokens: dict[str, str],
    consoles: list[str],
    *,
    host: str,
    first_port: int,
    low_poly: bool,
    supervisor: str | None,
    allow_remote: bool = False,
    scripted: list[str] | None = None,
) -> None:
    """Run one console per id until cancelled; prints the URLs once all are up.

    The consoles in ``scripted`` run the scenario's behaviours (watched, not operated).
    """
    auto = set(scripted or ())
    apps = [
        ConsoleApp(
            url,
            c,
            tokens[c],
            host=host,
            port=first_port + i,
            low_poly=low_poly,
            allow_remote=allow_remote,
            scripted=c in auto,
        )
        for i, c in enumerate(consoles)
    ]
    tasks = [asyncio.create_task(a.run(), name=f"console-{a.console_id}") for a in apps]
    try:
        pending: set[asyncio.Task[Any]] = {asyncio.create_task(a.started.wait()) for a in apps}
        while pending:  # every console up, or the first failure raised
            done, pending = await asyncio.wait(
                pending | set(tasks), return_when=asyncio.FIRST_COMPLETED
            )
            for t in done:
                if t in tasks:
                    t.result()  # a console ended before it started: its error
            pending -= set(tasks)
        print(f"\nmmteleop is up. Overview: {url}/  (token: {supervisor or '-'})", flush=True)
        if supervisor:
            print(f"  open {url}/#token={supervisor}", flush=True)
        for a in apps:
            who = (
                f"scripted: {a.client.scripted_behaviour}, watch it"
                if a.console_id in auto
                else f"for you, operator token {tokens[a.console_id]}"
            )
            print(f"  console {a.console_id}: {a.url}   ({who})", flush=True)
        print("Ctrl-C stops everything.", flush=True)
        await asyncio.gather(*tasks)
    finally:
        for a in apps:
            a.stop()
        for t in tasks:
            t.cancel()
        with contextlib.suppress(BaseException):
            await asyncio.gather(*tasks, return_exceptions=True)


def run_up(
    scenario: str,
    *,
    host: str,
    port: int,
    low_poly: bool,
    log: Path | None,
    resume: bool = False,
    emulate: bool = True,
    allow_remote_consoles: bool = False,
    scripted: str | list[str] | None = None,
) -> int:
    """Server + simulated arm(s) + one console per operator, until Ctrl-C.

    The server binds ``host``; the consoles bind loopback unless
    ``allow_remote_consoles`` (then ``host`` too, with a warning): a console page
    holds its operator's authority and has no login of its own. ``scripted``
    (``"c2,c3"``) names the consoles the scenario's behaviours operate.
    """
    sc = load_scenario(resolve_scenario(scenario))
    auto = parse_scripted(scripted, sc.console_ids)
    console_host = host if allow_remote_consoles else "127.0.0.1"
    check_bind(console_host, allow_remote_consoles)
    log = log or Path("out/up") / f"{sc.name}.sqlite"
    log.parent.mkdir(parents=True, exist_ok=True)
    token_file = log.with_name(log.name + ".tokens.json")
    if not resume:
        for suffix in ("", "-wal", "-shm", ".tokens.json"):
            Path(str(log) + suffix).unlink(missing_ok=True)
    env = dict(os.environ, MMTELEOP_SUPERVISORS=json.dumps([SUPERVISOR]))
    cmd = [
        sys.executable,
        "-m",
        "mmteleop.cli",
        "server",
        scenario,
        "--host",
        host,
        "--port",
        str(port),
        "--log",
        str(log),
    ] + ([] if emulate else ["--no-emulate"])
    url = f"http://{host}:{port}"
    print(f"starting the mediation server for {sc.name} on {url} ...", flush=True)
    proc = subprocess.Popen(cmd, env=env)
    try:
        wait_healthy(url, proc=proc)
        tokens = read_tokens(token_file)
        asyncio.run(
            run_consoles(
                url,
                tokens,
                list(sc.console_ids),
                host=console_host,
                first_port=CONSOLE_PORT,
                low_poly=low_poly,
                supervisor=tokens.get(SUPERVISOR),
                allow_remote=allow_remote_consoles,
                scripted=auto,
            )
        )
    except KeyboardInterrupt:
        print("\nstopping ...", flush=True)
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
    return 0


def run_one_console(
    url: str, operator: str, token: str, *, host: str, port: int, low_poly: bool,
    allow_remote: bool = False, allowed_origins: tuple[str, ...] = (),
) -> int:  # fmt: skip
    """``mmteleop console``: one console joining a server elsewhere, until Ctrl-C.

    On the operator's own machine (loopback, the default) this is the normal
    multi-site set-up; a non-loopback ``host`` needs ``allow_remote``.
    ``allowed_origins`` (``--console-origin``): where else the page may be used
    from, e.g. a proxy (docs/security.md, "Console pages").
    """
    app = ConsoleApp(url, operator, token, host=host, port=port, low_poly=low_poly,
                     allow_remote=allow_remote, allowed_origins=allowed_origins)  # fmt: skip

    async def main() -> None:
        task = asyncio.create_task(app.run())
        started = asyncio.create_task(app.started.wait())
        await asyncio.wait([task, started], return_when=asyncio.FIRST_COMPLETED)
        if task.done():
            await task
        print(f"console {operator}: {app.url}  (server {url})", flush=True)
        await task

    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(main())
    return 0
