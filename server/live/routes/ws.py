"""``/ws``: one WebSocket per console (or observer).

Protocol: see :mod:`mmteleop.wire`. The first frame authenticates (token or
ticket, never the URL); an ``Origin`` header must be on the allowlist. Every frame
after that is size-checked, rate-limited, validated by the shared message models
and the ingress guard; a refused frame gets an ``error`` frame naming the problem
and changes nothing. Close codes: 4401 not authenticated, 4403 forbidden origin,
4409 replaced by a newer connection of the same console, 4426 another protocol
version (:data:`mmteleop.wire.PROTOCOL_VERSION`, checked in the ``auth`` frame before
the token), 4429 too slow a reader.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from mmteleop import wire
from mmteleop.errors import MessageError, MMTeleopError
from mmteleop.messages import decode
from mmteleop.server.live import guard
from mmteleop.server.live.auth import AuthError, Principal, RateLimiter, Role
from mmteleop.server.live.estop import ResetRefused
from mmteleop.server.live.faults import EngineFailed
from mmteleop.server.live.guard import IngressError, log_reject
from mmteleop.server.live.state import LiveState
from mmteleop.wire import CLIENT_FRAME, AuthFrame, EstopFrame, ResetFrame, SendFrame, SyncFrame

router = APIRouter(tags=["websocket"])

_FRAME_TAGS = ("auth", "send", "sync", "estop", "reset")
OUTBOX_LIMIT = 20000  # frames queued for one socket before it counts as stuck


def origin_allowed(state: LiveState, origin: str | None, allowed: list[str] | None = None) -> bool:
    """No Origin (not a browser) or one on the allowlist (``allowed``: the app's, which
    adds the server's own address to the settings' origins, as REST checks them)."""
    return origin is None or origin in (allowed or state.settings.allowed_origins)


def _validation_text(err: ValidationError) -> tuple[str | None, str]:
    e = err.errors(include_url=False)[0]
    parts = list(e["loc"])
    if len(parts) > 1 and parts[0] in _FRAME_TAGS:  # the union's tag, not a field
        parts = parts[1:]
    loc = ".".join(str(p) for p in parts) or None
    return loc, f"{loc}: {e['msg']}" if loc else e["msg"]


class Connection:
    """One authenticated socket."""

    def __init__(self, state: LiveState, ws: WebSocket, who: Principal) -> None:
        self.state = state
        self.ws = ws
        self.who = who
        # (frame, the t_due it delivers or None, the log batch it must wait for or 0):
        # the writer times each delivery and sends an ack only after its commit.
        self.outbox: asyncio.Queue[tuple[str, float | None, int] | None] = asyncio.Queue()
        self.limiter: RateLimiter = state.limits.ws[who.name]  # shared by the token's sockets
        self.bytes: RateLimiter = state.limits.bytes[who.name]
        self.closed = False
        self.close_code = 1000

    def sink(self, text: str) -> None:
        if self.closed:
            return
        if self.outbox.qsize() > OUTBOX_LIMIT:
            self.close_code = 4429
            self.closed = True
            self.outbox.put_nowait(None)
            return
        self.outbox.put_nowait((text, self.state.engine.sockets.delivering, 0))

    def send(self, frame: dict[str, Any]) -> None:
        self.sink(json.dumps(frame))

    async def writer(self) -> None:
        stats = self.state.delivery
        while True:
            item = await self.outbox.get()
            if item is None:
                with contextlib.suppress(Exception):
                    await self.ws.close(self.close_code)
                return
            text, t_due, commit = item
            if commit:  # an ack: only once the message's rows are on disk
                await self.state.log.committed(commit)
            await self.ws.send_text(text)
            if t_due is not None:  # written to the socket: how long after its due time
                stats.add(t_due, self.state.now() - t_due, self.state.settings.lag_warn_s)

    def close(self, code: int) -> None:
        """Close from the server side (the writer sends the close frame)."""
        self.close_code = code
        self.closed = True
        self.outbox.put_nowait(None)

    def refuse(self, err: IngressError, raw: str | None, id: int | None = None) -> None:
        log_reject(self.state, self.who.name, err, raw)
        self.send(wire.error(err.code, err.detail, status=err.status, field=err.field, id=id))

    # -- frames ----------------------------------------------------------------------
    def on_text(self, raw: str) -> None:
        s = self.state
        now = s.now()
        size = len(raw) if raw.isascii() else len(raw.encode())
        # The rate limits come first: a flood of any kind (oversized frames too) costs
        # one bucket operation per frame, nothing logged but one row per 100 refused.
        if not self.limiter.allow(now) or not self.bytes.allow(now, min(size, self.bytes.burst)):
            self.limiter.refused += 1
            if self.limiter.refused % 100 == 1:  # log a flood, not every frame of it
                s.engine.reject(
                    self.who.name,
                    now,
                    "rate_limited",
                    f"{self.limiter.refused} frames refused so far",
                    None,
                )
            s.limits.count("rate_limited")
            self.send(
                wire.error(
                    "rate_limited",
                    f"over {s.settings.ws_rate_per_s:g} frames or "
                    f"{s.settings.ingress_bytes_per_s:g} bytes per second; frame dropped",
                    status=429,
                )
            )
            return
        if size > s.settings.frame_max_bytes:
            detail = f"frame of {size} bytes; the limit is {s.settings.frame_max_bytes}"
            self.refuse(IngressError(413, "too_large", detail), raw)
            return
        try:
            frame = CLIENT_FRAME.validate_json(raw)
        except ValidationError as err:
            field, text = _validation_text(err)
            self.refuse(IngressError(422, "malformed", f"bad frame: {text}", field), raw)
            return
        if isinstance(frame, SyncFrame):
            t2 = s.now()
            self.send({"type": "sync_reply", "t1": frame.t1, "t2": t2, "t3": s.now()})
            return
        if isinstance(frame, AuthFrame):
            self.refuse(IngressError(409, "already_authenticated", "already authenticated"), None)
            return
        role = self.who.role
        may_stop = role is not Role.OBSERVER
        if not (role is Role.OPERATOR or (may_stop and isinstance(frame, EstopFrame | ResetFrame))):
            what = "stop or reset" if isinstance(frame, EstopFrame | ResetFrame) else "send"
            self.refuse(
                IngressError(
                    403, "observer", f"{self.who.name} is {role.noun} token and may not {what}"
                ),
                raw,
            )
            return
        console = self.who.name
        try:
            if isinstance(frame, EstopFrame):
                s.engine.press_estop(console, now, frame.reason)
            elif isinstance(frame, ResetFrame):
                try:
                    s.engine.reset(console, now, supervisor=role is Role.SUPERVISOR)
                except EngineFailed:
                    raise
                except ResetRefused as err:
                    self.refuse(IngressError(403, err.code, str(err)), None)
                except MMTeleopError as err:
                    self.refuse(IngressError(409, "not_estopped", str(err)), None)
            elif isinstance(frame, SendFrame):
                self.on_send(frame, raw, now)
        except EngineFailed as err:
            self.send(wire.error(err.code, err.detail, status=err.status,
                                   id=getattr(frame, "id", None)))  # fmt: skip

    def on_send(self, frame: SendFrame, raw: str, now: float) -> None:
        try:
            msg = decode(json.dumps(frame.msg))
        except MessageError as err:
            self.refuse(IngressError.from_message_error(err), raw, frame.id)
            return
        except ValueError as err:  # NaN cannot even be re-encoded in some payloads
            self.refuse(IngressError(422, "malformed", str(err)), raw, frame.id)
            return
        try:
            guard.check(self.state.engine, self.who.name, frame.dst, msg, now)
        except IngressError as err:
            self.refuse(err, raw, frame.id)
            return
        due = self.state.engine.ingress(self.who.name, frame.dst, msg, now)
        if frame.id is not None:
            text = json.dumps({"type": "ack", "id": frame.id, "t": now, "t_due": due})
            # Sent by the writer once the log has committed the message (its batch).
            self.outbox.put_nowait((text, None, self.state.log.flushed_seq))


async def _authenticate(state: LiveState, ws: WebSocket) -> Principal | None:
    addr = ws.client.host if ws.client else "unknown"
    fails = state.limits.auth_fail[addr]
    try:
        raw = await asyncio.wait_for(ws.receive_text(), state.settings.auth_timeout_s)
    except TimeoutError:
        await _deny(ws, AuthError(401, "auth_timeout", "no auth frame in time"))
        return None
    except (WebSocketDisconnect, KeyError, RuntimeError):
        return None
    try:
        frame = CLIENT_FRAME.validate_json(raw)
    except ValidationError:
        if not await _deny_failed(state, fails, ws):
            await _deny(
                ws,
                AuthError(
                    401,
                    "auth_required",
                    'first frame must be {"type": "auth", "token": ...} or {"ticket": ...}',
                ),
            )
        return None
    try:
        if not isinstance(frame, AuthFrame):
            raise AuthError(401, "auth_required", f"first frame must be 'auth', got {frame.type!r}")
        if frame.version != wire.PROTOCOL_VERSION:
            state.limits.count("protocol_version")
            detail = wire.version_mismatch(frame.version, wire.PROTOCOL_VERSION)
            with contextlib.suppress(Exception):
                await ws.send_text(json.dumps(wire.error("protocol_version", detail, status=426)))
                await ws.close(wire.PROTOCOL_CLOSE, "protocol version mismatch")
            return None
        if frame.ticket:
            return state.tokens.redeem(frame.ticket, state.now())
        return state.tokens.check(frame.token)
    except AuthError as err:
        if not await _deny_failed(state, fails, ws):
            state.limits.count(err.code)
            await _deny(ws, err)
        return None


async def _deny_failed(state: LiveState, fails: RateLimiter, ws: WebSocket) -> bool:
    """Charge a failed authentication; past the address's budget close with 4429 (True)."""
    now = state.now()
    if fails.empty(now):
        state.limits.count("auth_rate_limited")
        await _deny(ws, AuthError(429, "auth_rate_limited",
                                  "too many failed authentications from this address"))  # fmt: skip
        return True
    fails.charge(now, 1.0)
    return False


async def _deny(ws: WebSocket, err: AuthError) -> None:
    with contextlib.suppress(Exception):
        await ws.send_text(json.dumps(wire.error(err.code, err.detail, status=err.status)))
        await ws.close({401: 4401, 429: 4429}.get(err.status, 4403), err.code)


@router.websocket("/ws")
async def websocket(ws: WebSocket) -> None:
    """A console's stream: commands in; states, grants, shared commands, rejections out."""
    state: LiveState = ws.app.state.live
    origin = ws.headers.get("origin")
    if not origin_allowed(state, origin, getattr(ws.app.state, "allowed_origins", None)):
        await ws.close(4403, "origin not allowed")
        return
    await ws.accept()
    who = await _authenticate(state, ws)
    if who is None:
        return
    conn = Connection(state, ws, who)
    state.sockets.setdefault(who.name, set()).add(conn)  # closed if the token is revoked
    key = id(conn)
    now = state.now()
    info = {
        "time_base": state.time_base(),
        "scenario": state.scenario.name,
        "estop": None if state.engine.estop is None else state.engine.estop.__dict__,
    }
    conn.send(wire.welcome(who.name, who.role.value, now, info))  # first in the outbox
    if who.role is Role.OPERATOR:
        old = state.closers.get(who.name)
        state.closers[who.name] = conn
        state.engine.connect(who.name, conn.sink, now)
        if old is not None:
            old.close(4409)
    else:
        state.engine.sockets.add_viewer(key, conn.sink)
    writer = asyncio.create_task(conn.writer())
    try:
        while not conn.closed:
            event = await ws.receive()
            if event["type"] == "websocket.disconnect":
                break
            text = event.get("text")
            if text is None and event.get("bytes") is not None:
                try:
                    text = event["bytes"].decode()
                except UnicodeDecodeError:
                    conn.refuse(IngressError(422, "malformed", "binary frame is not UTF-8"), None)
                    continue
            if text is not None:
                conn.on_text(text)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        conn.closed = True
        state.sockets.get(who.name, set()).discard(conn)
        if who.role is Role.OPERATOR:
            state.engine.disconnect(who.name, conn.sink, state.now())
            if state.closers.get(who.name) is conn:
                del state.closers[who.name]
        else:
            state.engine.sockets.add_viewer(key, None)
        conn.outbox.put_nowait(None)
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await asyncio.wait_for(writer, 1.0)
        writer.cancel()
