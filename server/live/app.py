"""``create_app(settings, clock)``: the live mediation server as a FastAPI app.

The lifespan (no import-time globals) loads the scenario, opens the session log
(resuming it if it has runs: the session time continues after the last logged
time, permissions start empty, each arm starts holding at its last logged
state), creates or reuses the operator tokens, builds the
:class:`~mmteleop.server.live.engine.LiveEngine` and, on a real-time clock, starts the one
driver task that pumps it when its earliest item is due. With ``foxglove_port`` set,
every log row also goes to the live Foxglove stream (:mod:`mmteleop.server.live.foxglove_stream`).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import gc
import json
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.types import ASGIApp, Receive, Scope, Send

from mmteleop.clock import Clock, WallClock, is_realtime
from mmteleop.errors import ConfigError, MessageError
from mmteleop.hosts import host_allowed, parse_allowed
from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.scenarios.virtual.warmup import warm_up
from mmteleop.server.live.auth import AuthError, TokenStore, token_hash
from mmteleop.server.live.driver import drive, on_driver_done
from mmteleop.server.live.engine import LiveEngine
from mmteleop.server.live.faults import EngineFailed
from mmteleop.server.live.gate import Gate
from mmteleop.server.live.guard import IngressError
from mmteleop.server.live.reads import FastReads
from mmteleop.server.live.responses import AUTHENTICATED, COMMANDING, PUBLIC
from mmteleop.server.live.routes import (
    auth,
    control,
    health,
    overview,
    session,
    timesync,
    tokens,
    ws,
)
from mmteleop.server.live.sessionlog import SessionLog
from mmteleop.server.live.settings import Settings
from mmteleop.server.live.state import LiveState
from mmteleop.server.live.turns import TurnTaking


def build_state(settings: Settings, clock: Clock) -> LiveState:
    """Everything a server run needs (the lifespan's work, callable from tests)."""
    scenario = load_scenario(resolve_scenario(settings.scenario))
    log = SessionLog(settings.log_path, settings.log_synchronous)
    offset, resume = 0.0, None
    if log.resumed:
        if log.get("scenario") not in (None, scenario.name):
            raise ConfigError(
                f"{settings.log_path} is a log of scenario {log.get('scenario')!r}, "
                f"not {scenario.name!r}; use another --log"
            )
        # Session time goes on through the downtime (a client's clock never sees it
        # jump back), and never restarts before the last logged time.
        last = log.last_time() or 0.0
        down = max(0.0, time.time() - (log.last_wall() or time.time()))
        offset = max(0.0, last + max(down, 1e-3) - clock.now)
        resume = log.last_samples()
    log.set("scenario", scenario.name)
    # the scenario itself: export and score need no --scenario (a looped one is no file)
    log.set("scenario_json", scenario.model_dump_json(exclude_none=True))
    t0 = clock.now + offset
    engine = LiveEngine(
        scenario,
        log,
        emulate=settings.emulate_delays,
        lease_s=settings.lease_s,
        seed=settings.seed,
        t0=t0,
        resume=resume,
        plant_step_s=settings.plant_step_s,
        lag_warn_s=settings.lag_warn_s,
        max_commands=settings.max_commands,
        max_horizon_s=settings.max_horizon_s,
        max_queued=settings.max_queued,
    )
    if log.resumed:
        events = [(r.kind or "", r.src or "", r.t, r.json() or {})
                  for r in log.rows("dir = 'event' AND kind IN ('estop', 'reset')",
                                    derived=False)]  # fmt: skip
        engine.restore_estop(events, t0)
    token_file = settings.resolved_token_file()
    reuse = None
    if log.resumed:  # same session: keep the tokens the launcher already has
        old = TokenStore.read(token_file)
        hashes = log.get("token_hashes")
        if old and hashes and {n: token_hash(t) for n, t in old.items()} == json.loads(hashes):
            reuse = old
    tokens = TokenStore.create(
        scenario.console_ids,
        list(settings.observers),
        dict(settings.tokens),
        reuse,
        supervisors=list(settings.supervisors),
    )
    tokens.write(token_file)
    log.set("token_hashes", json.dumps(tokens.hashes()))
    kind = "resume" if log.resumed else "start"
    log.append(
        t0,
        "event",
        kind=kind,
        body={
            "run": log.run,
            "scenario": scenario.name,
            "emulate_delays": settings.emulate_delays,
            "resumed_arms": sorted(resume or {}),
        },
    )
    log.flush()
    return LiveState(settings, scenario, clock, offset, log, engine, tokens)


class HostAndOrigin:
    """Refuse a request whose ``Host`` this server does not serve, or whose ``Origin`` is
    not on the allowlist (403, before anything else; WebSocket upgrades too).

    ``Host``: :func:`mmteleop.hosts.host_allowed` with the bind address, the port the
    request came in on, ``hosts`` (the allowed origins' hosts and ``allowed_hosts``).
    A page of another site that reaches the server under a name of its own (DNS
    rebinding) is refused even before its token would be (docs/security.md).
    """

    def __init__(self, app: ASGIApp, allowed: list[str], bind_host: str,
                 hosts: frozenset[str]) -> None:  # fmt: skip
        self.app = app
        self.allowed = set(allowed)
        self.bind_host = bind_host
        self.hosts = hosts

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] in ("http", "websocket"):
            headers = dict(scope["headers"])
            host = headers.get(b"host")
            server = scope.get("server") or (None, 0)
            port = int(server[1] or 0)
            if not host_allowed(host.decode("latin-1") if host else None, self.bind_host,
                                port, self.hosts):  # fmt: skip
                shown = host.decode("latin-1") if host else "(none)"
                await _forbid(scope, receive, send, "host",
                              f"Host {shown!r} is not a name this server answers to; add it "
                              "to MMTELEOP_ALLOWED_HOSTS if it is one")  # fmt: skip
                return
            origin = headers.get(b"origin")
            if (scope["type"] == "http" and origin is not None
                    and origin.decode("latin-1") not in self.allowed):  # fmt: skip
                await _forbid(scope, receive, send, "origin",
                              f"origin {origin.decode()!r} is not allowed")  # fmt: skip
                return
        await self.app(scope, receive, send)


async def _forbid(scope: Scope, receive: Receive, send: Send, code: str, detail: str) -> None:
    if scope["type"] == "websocket":  # refused before the upgrade: the client sees 403
        await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})
        return
    resp = JSONResponse({"code": code, "detail": detail}, status_code=403)
    await resp(scope, receive, send)


def server_hosts(settings: Settings, origins: list[str]) -> frozenset[str]:
    """The ``Host`` values allowed beyond the bind address and loopback names: the hosts
    of the allowed origins (a proxy's public name) and ``allowed_hosts``."""
    hosts: set[str] = set(parse_allowed(settings.allowed_hosts, "allowed host")[0])
    for origin in origins:
        with contextlib.suppress(ConfigError):  # CORS takes any string; no host in it
            hosts |= parse_allowed([origin])[0]
    return frozenset(hosts)


def allowed_origins(settings: Settings) -> list[str]:
    """The allowlist: the settings' origins plus the server's own (its page calls it)."""
    hosts = [settings.host]
    if settings.host in ("127.0.0.1", "localhost", "0.0.0.0", "::"):
        hosts += ["127.0.0.1", "localhost"]
    own = [f"{scheme}://{h}:{settings.port}" for h in hosts for scheme in ("http", "https")]
    return list(dict.fromkeys([*settings.allowed_origins, *own]))


ReadyHook = Callable[[dict[str, str], bool, float], None]
"""Called once the server state exists: (tokens by party, resumed, session start [s])."""


def create_app(settings: Settings | None = None, clock: Clock | None = None, *,
               on_ready: ReadyHook | None = None) -> FastAPI:  # fmt: skip
    """The live server app. ``clock`` defaults to a :class:`WallClock` (real time), started
    after the warm-up (:mod:`mmteleop.scenarios.virtual.warmup`), which runs before anything is
    served."""
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        nonlocal clock
        if clock is None:  # serving for real: compile and load first, then start the clock
            warm_up(load_scenario(resolve_scenario(settings.scenario)))
            # What the warm-up loaded lives as long as the server: out of the collector's
            # sight, a full collection (which a flood of requests brings on sooner) no
            # longer walks the arm models and the compiled code. Before the clock starts:
            # the collection takes ~0.1 s, which the first items would count as lag.
            gc.collect()
            gc.freeze()
            clock = WallClock()
        state = build_state(settings, clock)
        app.state.live = state
        stream = None
        if settings.foxglove_port is not None:  # the live Foxglove stream: log rows, queued
            from mmteleop.server.live.foxglove_front import OriginPolicy
            from mmteleop.server.live.foxglove_stream import FoxgloveStream

            try:
                policy = OriginPolicy.of(settings.foxglove_origins,
                                         settings.foxglove_allow_no_origin)  # fmt: skip
                stream = FoxgloveStream(state.scenario, settings.foxglove_host,
                                        settings.foxglove_port, policy)  # fmt: skip
            except ConfigError:
                state.log.close()
                raise
            state.log.taps.append(stream.put)
        app.state.foxglove = stream
        if on_ready is not None:
            on_ready(state.tokens.by_name(), state.log.resumed, state.engine.t0)
        if is_realtime(clock):
            state.log.start_writer(asyncio.get_running_loop())  # commits off the loop
            state.engine.lag.reset()  # lags count from serving on
            state.delivery.reset()
            state.driver = asyncio.create_task(drive(state), name="mmteleop-engine")
            state.driver.add_done_callback(functools.partial(on_driver_done, state))
        try:
            yield
        finally:
            state.stopping = True
            for conn in list(state.closers.values()):
                conn.close(1001)
            if state.driver is not None:
                state.driver.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await state.driver
            failure = state.engine.failure
            body = {"run": state.log.run, "failed": None if failure is None else failure.as_dict()}
            state.log.append(state.now(), "event", kind="stop", body=body)
            state.log.close()
            if stream is not None:
                stream.stop()

    app = FastAPI(
        title="mmteleop live mediation server",
        version="1",
        lifespan=lifespan,
        description="Shared teleoperation under large delays: the mediation node and the "
        "simulated arms on the wall clock. Authenticate with 'Authorization: Bearer <token>'; "
        "WebSocket /ws: first frame {'type': 'auth', 'token' | 'ticket': ...}.",
    )
    app.include_router(health.router, responses=PUBLIC)
    for r in (session.router, auth.router, timesync.router, overview.router, tokens.router):
        app.include_router(r, responses=AUTHENTICATED)
    for r in (control.router, control.safety):
        app.include_router(r, responses={**AUTHENTICATED, **COMMANDING})
    app.include_router(ws.router)
    # Outermost first: a turn between the scheduler's items (mmteleop.server.live.turns),
    # CORS headers on every answer, then Host and the Origin allowlist, then
    # the gate (who, how often, how big: before any body is read), then the cached
    # session reads (mmteleop.server.live.reads.FastReads), then the routes.
    origins = allowed_origins(settings)
    app.state.allowed_origins = origins  # the WebSocket route checks the same list
    app.add_middleware(FastReads, reads=session.READS)  # cached reads, past the gate
    app.add_middleware(Gate, limit=settings.body_max_bytes)
    app.add_middleware(HostAndOrigin, allowed=origins, bind_host=settings.host,
                       hosts=server_hosts(settings, origins))  # fmt: skip
    app.add_middleware(
        CORSMiddleware,
        allow_origins=origins,
        allow_methods=["GET", "POST"],
        allow_headers=["Authorization", "Content-Type"],
    )
    app.add_middleware(TurnTaking, extra=session.rebuild_cost)  # outermost: a gap first

    @app.exception_handler(AuthError)
    async def _auth(_: Request, err: AuthError) -> JSONResponse:
        headers = {"WWW-Authenticate": "Bearer"} if err.status == 401 else None
        return JSONResponse({"code": err.code, "detail": err.detail}, err.status, headers=headers)

    @app.exception_handler(EngineFailed)
    async def _failed(_: Request, err: EngineFailed) -> JSONResponse:
        return JSONResponse({"code": err.code, "detail": err.detail}, err.status)

    @app.exception_handler(IngressError)
    async def _ingress(_: Request, err: IngressError) -> JSONResponse:
        body = {"code": err.code, "detail": err.detail, "field": err.field}
        return JSONResponse(body, err.status)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, err: RequestValidationError) -> JSONResponse:
        # The default handler echoes the input, which fails for NaN/inf; name fields only.
        errors = [{"loc": [str(p) for p in e["loc"]], "msg": e["msg"], "type": e["type"]}
                  for e in err.errors()]  # fmt: skip
        first = errors[0] if errors else {"loc": [], "msg": "invalid request"}
        field = ".".join(first["loc"]) or None
        detail = "; ".join(f"{'.'.join(e['loc'])}: {e['msg']}" for e in errors[:5])
        return JSONResponse({"code": "malformed", "detail": detail, "field": field,
                             "errors": errors}, 422)  # fmt: skip

    @app.exception_handler(ValidationError)
    async def _model(_: Request, err: ValidationError) -> JSONResponse:
        # A message built inside a handler from checked parts: still the client's input.
        e = err.errors(include_url=False)[0] if err.errors() else {"loc": (), "msg": str(err)}
        field = ".".join(str(p) for p in e["loc"]) or None
        detail = f"{field}: {e['msg']}" if field else str(e["msg"])
        return JSONResponse({"code": "malformed", "detail": detail, "field": field}, 422)

    @app.exception_handler(MessageError)
    async def _message(_: Request, err: MessageError) -> JSONResponse:
        return JSONResponse({"code": "malformed", "detail": str(err), "field": err.field}, 422)

    return app
