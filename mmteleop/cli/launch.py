"""``mmteleop up`` and ``mmteleop console``: the whole live system from one command.

``up`` starts the mediation server (with the simulated arms) as a child process
(``mmteleop server``), waits for ``GET /health``, reads the operator tokens from
the server's token file, then runs one :class:`~mmteleop.console.app.viser_app.ConsoleApp` per
console of the scenario in this process (ports 8081, 8082, ...; viser moves on
when a port is busy, the printed URLs are the real ones). Ctrl-C stops the
consoles, then the server.

``up`` owns its server (docs/security.md, "``up`` and its processes"): it refuses
a server port that is already taken, hands its child a fresh nonce and trusts
``/health`` and the token file only once the child has proved it knows that nonce
(:func:`wait_own_server`, :mod:`mmteleop.ownership`), so no token goes to a server
it did not start. SIGINT, SIGTERM and SIGHUP all stop the consoles, then the
server; if ``up`` itself is killed, the child sees its parent pipe close and stops;
if the child dies, ``up`` stops too (:func:`child_exit`).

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
import signal
import socket
import ssl
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx

from mmteleop.console.app.viser_app import ConsoleApp, check_bind
from mmteleop.errors import ConfigError, MMTeleopError
from mmteleop.ownership import (
    NONCE_ENV,
    PARENT_FD_ENV,
    health_proof,
    new_challenge,
    new_nonce,
    proof_matches,
    tokens_digest,
)
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.server.live.auth import token_hash
from mmteleop.tls import CA_ENV, PIN_ENV, Trust, tls_failure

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


def check_port_free(host: str, port: int) -> None:
    """Refuse to start when ``host:port`` is taken (bound the way uvicorn binds it).

    Raises:
        MMTeleopError: the port is in use (or the address cannot be bound), or is 0.
    """
    if port == 0:
        raise MMTeleopError("up needs a fixed --port (0 would hide which port its server got)")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as err:
        raise MMTeleopError(f"--host {host!r}: {err}") from None
    for family, kind, proto, _, addr in infos:
        with socket.socket(family, kind, proto) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(addr)
            except OSError as err:
                raise MMTeleopError(
                    f"the server port {host}:{port} is taken ({err.strerror}); another server "
                    f"holds it: stop it or give up another --port. Nothing was started."
                ) from None


def wait_own_server(
    url: str,
    nonce: str,
    token_file: Path,
    proc: subprocess.Popen[bytes],
    timeout_s: float = 60.0,
    verify: ssl.SSLContext | None = None,
) -> dict[str, str]:
    """The tokens, once the server on ``url`` proved it is ``proc``, started with ``nonce``.

    Polls ``GET /health?challenge=C`` with a fresh challenge each time; the answer's
    ``proof`` must be the HMAC of C and the digest of the tokens in ``token_file``
    (:func:`mmteleop.ownership.health_proof`). A server that answers without it is
    not ours: nothing is sent to it, and ``up`` fails once its own child has exited
    (it could not bind) or the time is up. ``verify``: the trust for an ``https://``
    ``url`` (:class:`mmteleop.tls.Trust`); a refused certificate fails at once.

    Raises:
        MMTeleopError: the child exited, or no proof within ``timeout_s``; the message
            says whether a foreign server was answering on the port.
    """
    end = time.monotonic() + timeout_s
    foreign = ""
    while time.monotonic() < end:
        if proc.poll() is not None:
            why = f"the server exited with code {proc.returncode}"
            if foreign:
                why += f"; {foreign}"
            raise MMTeleopError(why + ". No token was sent anywhere.")
        challenge = new_challenge()
        try:
            r = httpx.get(f"{url}/health", params={"challenge": challenge}, timeout=1.0,
                          verify=verify if verify is not None else True)  # fmt: skip
        except httpx.HTTPError as err:
            refused = tls_failure(err)
            if refused is not None:  # the server presents a certificate not trusted here
                raise MMTeleopError(f"{url}: {refused}. No token was sent anywhere.") from None
            time.sleep(0.2)
            continue
        got = _proof_of(r)
        tokens = TokenFile(token_file).read()
        if tokens is not None and got is not None:
            digest = tokens_digest({n: token_hash(t) for n, t in tokens.items()})
            if proof_matches(health_proof(nonce, challenge, digest), got):
                return tokens
        if got is None:
            foreign = (f"another server answers on {url} (HTTP {r.status_code}, no proof: "
                       f"it is not the one up started)")  # fmt: skip
        elif tokens is not None:
            foreign = (f"the proof on {url} does not match the token file {token_file} "
                       f"(a foreign server, or a token file it did not write)")  # fmt: skip
        time.sleep(0.2)
    raise MMTeleopError(
        f"{url}: no proof from the server up started within {timeout_s:g} s"
        + (f"; {foreign}" if foreign else "")
        + ". No token was sent anywhere."
    )


def _proof_of(r: httpx.Response) -> str | None:
    """The ``proof`` of a ``/health`` answer, or None (not JSON, no proof)."""
    try:
        body = r.json()
    except ValueError:
        return None
    got = body.get("proof") if isinstance(body, dict) else None
    return got if isinstance(got, str) else None


class TokenFile:
    """The server's token file: party -> token, or None while it is missing or partial."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def read(self) -> dict[str, str] | None:
        try:
            return {k: str(v["token"]) for k, v in json.loads(self.path.read_text()).items()}
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return None


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
"""What stops ``up``: Ctrl-C, ``kill``, and the terminal (or session) going away."""


class StopSignals:
    """SIGINT, SIGTERM and SIGHUP stop ``up`` cleanly, once, terminal or not.

    Outside the event loop the first one raises KeyboardInterrupt; inside it
    (:meth:`on_loop`) it cancels the main task, so the consoles stop through their
    ``finally``. Later ones are ignored while the clean-up runs (the server child
    stops on its own anyway once ``up`` is gone, :mod:`mmteleop.ownership`).
    """

    def __init__(self) -> None:
        self.fired: list[int] = []
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, _frame: object) -> None:
        if self.fired:
            return
        self.fired.append(signum)
        raise KeyboardInterrupt

    def install(self) -> None:
        """Our handler for each signal (again after an event loop put back its own)."""
        for sig in STOP_SIGNALS:
            old = signal.signal(sig, self._handler)
            self._old.setdefault(sig, old)

    def restore(self) -> None:
        """The handlers from before :meth:`install`."""
        for sig, old in self._old.items():
            signal.signal(sig, old)

    def on_loop(self, task: asyncio.Task[Any]) -> None:
        """While the running loop runs: each signal cancels ``task`` (the first one)."""
        loop = asyncio.get_running_loop()

        def cancel(sig: int) -> None:
            if not self.fired:
                self.fired.append(sig)
                task.cancel()

        for sig in STOP_SIGNALS:
            loop.add_signal_handler(sig, cancel, sig)


async def child_exit(proc: subprocess.Popen[bytes], every_s: float = 0.5) -> None:
    """Return never; raise once the server child has exited.

    ``up`` then stops: its consoles would otherwise reconnect, tokens and all, to
    whatever takes the port next.

    Raises:
        MMTeleopError: the child's exit code.
    """
    while proc.poll() is None:
        await asyncio.sleep(every_s)
    raise MMTeleopError(
        f"the server exited with code {proc.returncode}; up stops (its consoles would "
        "otherwise reconnect to whatever takes the port next)"
    )


def stop_server(proc: subprocess.Popen[bytes], timeout_s: float = 10.0) -> None:
    """SIGTERM the server child, SIGKILL it if it hangs, and reap it."""
    if proc.poll() is None:
        proc.terminate()
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5.0)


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
    loop: bool = False,
    ssl_certfile: Path | None = None,
    ssl_keyfile: Path | None = None,
    trust: Trust | None = None,
    server_name: str | None = None,
) -> int:
    """Server + simulated arm(s) + one console per operator, until Ctrl-C.

    ``loop``: the scenario's sub-tasks repeat every ``duration_s`` without end
    (:mod:`mmteleop.scenarios.schema.looping`; the file is written beside the log and served).

    The server binds ``host``; the consoles bind loopback unless
    ``allow_remote_consoles`` (then ``host`` too, with a warning): a console page
    holds its operator's authority and has no login of its own. ``scripted``
    (``"c2,c3"``) names the consoles the scenario's behaviours operate.

    TLS (docs/deployment.md, "TLS"): ``ssl_certfile``/``ssl_keyfile`` go to the
    server child, which then serves only ``https://``/``wss://``; ``up`` itself and
    its consoles reach it as ``https://SERVER_NAME:PORT`` (``server_name``: a name
    on the certificate, default ``host``) and verify it with ``trust`` (a CA file
    or a pin, else the system's trust store), as ``mmteleop console`` does.
    """
    sc = load_scenario(resolve_scenario(scenario))
    trust = trust or Trust()
    if ssl_keyfile is not None and ssl_certfile is None:
        raise ConfigError("--ssl-keyfile needs --ssl-certfile")
    for what, f in (("--ssl-certfile", ssl_certfile), ("--ssl-keyfile", ssl_keyfile)):
        if f is not None and not f.is_file():
            raise ConfigError(f"{what} {f}: no such file")
    tls = ssl_certfile is not None
    url = f"{'https' if tls else 'http'}://{server_name or host}:{port}"
    verify = trust.for_url(url)  # a CA or pin without TLS is refused here
    check_port_free(host, port)  # before anything is written or deleted
    if loop:
        from mmteleop.scenarios.schema.looping import write_looped

        folder = (log or Path("out/up") / f"{sc.name}.sqlite").parent
        folder.mkdir(parents=True, exist_ok=True)
        scenario = str(write_looped(sc, folder / f"{sc.name}-looped.toml"))
        sc = load_scenario(scenario)
    auto = parse_scripted(scripted, sc.console_ids)
    console_host = host if allow_remote_consoles else "127.0.0.1"
    check_bind(console_host, allow_remote_consoles)
    log = log or Path("out/up") / f"{sc.name}.sqlite"
    log.parent.mkdir(parents=True, exist_ok=True)
    token_file = log.with_name(log.name + ".tokens.json")
    if not resume:
        for suffix in ("", "-wal", "-shm", ".tokens.json"):
            Path(str(log) + suffix).unlink(missing_ok=True)
    nonce = new_nonce()
    env = dict(os.environ, MMTELEOP_SUPERVISORS=json.dumps([SUPERVISOR]))
    env[NONCE_ENV] = nonce  # in the environment: argv is readable by every local user
    if server_name and server_name != host:  # the overview page is opened by that name
        env[ORIGINS_ENV] = json.dumps(_origins_with(os.environ.get(ORIGINS_ENV), url))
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
    if ssl_certfile is not None:
        cmd += ["--ssl-certfile", str(ssl_certfile)]
    if ssl_keyfile is not None:
        cmd += ["--ssl-keyfile", str(ssl_keyfile)]
    for var, value in ((CA_ENV, trust.ca_file), (PIN_ENV, trust.pin_sha256)):
        if value is not None:  # the consoles' clients read their trust from here
            os.environ[var] = str(value)
    print(f"starting the mediation server for {sc.name} on {url} ...", flush=True)
    stops = StopSignals()
    stops.install()
    watch_r, watch_w = os.pipe()  # the child's EOF on watch_r: up is gone
    env[PARENT_FD_ENV] = str(watch_r)
    try:
        try:
            proc = subprocess.Popen(cmd, env=env, pass_fds=(watch_r,))
        finally:
            os.close(watch_r)
        try:
            return _serve(proc, url, nonce, token_file, sc.console_ids, console_host,
                          low_poly, allow_remote_consoles, auto, stops, verify)  # fmt: skip
        finally:
            stop_server(proc)
    finally:
        os.close(watch_w)
        stops.restore()


ORIGINS_ENV = "MMTELEOP_ALLOWED_ORIGINS"


def _origins_with(current: str | None, url: str) -> list[str]:
    """``MMTELEOP_ALLOWED_ORIGINS`` (a JSON list, or unset) with ``url``'s origin added."""
    try:
        have = json.loads(current) if current else []
    except ValueError:
        raise ConfigError(f"{ORIGINS_ENV} is not a JSON list: {current!r}") from None
    if not isinstance(have, list):
        raise ConfigError(f"{ORIGINS_ENV} is not a JSON list: {current!r}")
    return list(dict.fromkeys([*map(str, have), url]))


END_POLL_S = 2.0  # [s] how often ``up`` asks the server whether the session has ended


async def announce_end(
    url: str, period_s: float = END_POLL_S, transport: httpx.AsyncBaseTransport | None = None,
    verify: ssl.SSLContext | None = None,
) -> str:
    """Print "session ended at T s" once ``GET /health`` says ``ended``; returns the line."""
    async with httpx.AsyncClient(base_url=url, timeout=5.0, transport=transport,
                                 verify=verify if verify is not None else True) as http:
        while True:
            with contextlib.suppress(httpx.HTTPError, ValueError):
                h = (await http.get("/health")).json()
                if h.get("status") == "ended":
                    line = (
                        f"session ended at {float(h['duration_s']):g} s (the scenario's "
                        "duration_s): the consoles and the overview say so; the server "
                        "refuses commands. Ctrl-C stops."
                    )
                    print(line, flush=True)
                    return line
            await asyncio.sleep(period_s)


def _serve(proc: subprocess.Popen[bytes], url: str, nonce: str, token_file: Path,
           consoles: list[str] | tuple[str, ...], console_host: str, low_poly: bool,
           allow_remote_consoles: bool, auto: list[str],
           stops: StopSignals, verify: ssl.SSLContext | None = None) -> int:  # fmt: skip
    """``up`` once its child runs: the proof, then the consoles until a stop signal."""

    async def main(tokens: dict[str, str]) -> None:
        task = asyncio.current_task()
        assert task is not None
        stops.on_loop(task)
        running = asyncio.create_task(run_consoles(
            url,
            tokens,
            list(consoles),
            host=console_host,
            first_port=CONSOLE_PORT,
            low_poly=low_poly,
            supervisor=tokens.get(SUPERVISOR),
            allow_remote=allow_remote_consoles,
            scripted=auto,
        ))  # fmt: skip
        watch = asyncio.create_task(child_exit(proc))
        end_notice = asyncio.create_task(announce_end(url, verify=verify))
        try:
            done, _ = await asyncio.wait({running, watch}, return_when=asyncio.FIRST_COMPLETED)
            if watch in done and stops.fired:
                return  # Ctrl-C in a terminal reaches the child too: it is stopping
            for t in done:
                t.result()
        finally:
            end_notice.cancel()
            for t in (running, watch):
                t.cancel()
            await asyncio.gather(running, watch, end_notice, return_exceptions=True)

    try:
        tokens = wait_own_server(url, nonce, token_file, proc, verify=verify)
        try:
            asyncio.run(main(tokens))
        finally:
            stops.install()  # the loop's close put the default handlers back
    except (KeyboardInterrupt, asyncio.CancelledError):
        print("\nstopping ...", flush=True)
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
