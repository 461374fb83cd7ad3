"""The door of every HTTP request: who is calling, how often, how much, before any body.

:class:`Gate` is a plain ASGI middleware, so it runs before FastAPI reads or parses
anything. For every HTTP request it

1. lets public paths (``/health``, the overview page and its assets, the API docs)
   and CORS preflights through, limited per client address (429 ``rate_limited``);
2. otherwise authenticates from the headers alone (``Authorization: Bearer``): a
   missing or unknown token is 401 at once; failed attempts past a budget per
   client address get 429 ``auth_rate_limited`` and a closed connection (a valid
   token is never locked out: local consoles share one address);
3. takes one unit of the token's REST rate limit (429 ``rate_limited``);
4. refuses a declared ``Content-Length`` over the limit (413), then reads the body
   chunk by chunk, stopping at the limit (413 ``too_large``, also for chunked
   bodies), and charges its bytes to the token's byte budget (429);
5. hands the checked principal (``scope["state"]["principal"]``) and the buffered
   body to the app.

Refusals here are counted (``/health`` ``refused``), not logged row by row: a
flood must not fill the disk. WebSockets pass through; ``/ws`` authenticates by
its first frame and uses the same per-address limit of failed attempts.
"""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from mmteleop.clock import is_realtime
from mmteleop.server.live.auth import AuthError, Principal

PUBLIC_PATHS = frozenset({"/health", "/", "/openapi.json", "/docs", "/docs/oauth2-redirect"})
PUBLIC_PREFIXES = ("/static/",)


def is_public(path: str) -> bool:
    """Whether ``path`` is served without a token."""
    return path in PUBLIC_PATHS or path.startswith(PUBLIC_PREFIXES)


def bearer(authorization: str | None) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header (None if absent)."""
    if not authorization:
        return None
    scheme, _, value = authorization.partition(" ")
    if scheme.lower() != "bearer" or not value.strip():
        raise AuthError(401, "bad_scheme", "use 'Authorization: Bearer <token>'")
    return value.strip()


def client_address(scope: Scope) -> str:
    client = scope.get("client")
    return str(client[0]) if client else "unknown"


async def _refuse(send: Send, scope: Scope, receive: Receive, status: int, code: str,
                  detail: str, headers: dict[str, str] | None = None,
                  hold_s: float = 0.0) -> None:  # fmt: skip
    if hold_s > 0:  # a client over its rate waits for its answer: a flood costs no CPU
        await asyncio.sleep(hold_s)
        turns = getattr(getattr(getattr(scope.get("app"), "state", None), "live", None),
                        "turns", None)  # fmt: skip
        if turns is not None:  # the answer, too, runs between the scheduler's items
            await turns.take(turns.party(scope))
    resp = JSONResponse({"code": code, "detail": detail}, status_code=status, headers=headers)
    await resp(scope, receive, send)


def _hold(state: Any) -> float:
    """How long a refusal for going too fast is held [s] (0 on a virtual clock)."""
    return float(state.settings.refusal_hold_s) if is_realtime(state.clock) else 0.0


class Gate:
    """Authentication, rate limits and the streaming body limit, before the app."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        state = getattr(getattr(scope.get("app"), "state", None), "live", None)
        if scope["type"] != "http" or state is None:
            await self.app(scope, receive, send)
            return
        now = state.now()
        limits = state.limits
        addr = client_address(scope)
        headers = {k.decode("latin-1"): v.decode("latin-1") for k, v in scope["headers"]}
        if scope["method"] == "OPTIONS" or is_public(scope["path"]):
            await self._public(state, scope, receive, send, headers, addr, now)
            return
        # What is refused before its body is read closes the connection (not drained).
        early = _closing(send) if _has_body(headers) else send
        p = await self._authenticate(state, scope, receive, early, headers, addr, now)
        if p is None:
            return
        if not limits.inflight.enter(p.name):
            await self._busy(state, scope, receive, early, p.name)
            return
        try:
            body = await self._read_body(state, scope, receive, send, headers, p, now)
            if body is None:
                return
            scope.setdefault("state", {})["principal"] = p
            await self.app(scope, _replay(body, receive), send)
        finally:
            limits.inflight.leave(p.name)

    async def _public(self, state: Any, scope: Scope, receive: Receive, send: Send,
                      headers: dict[str, str], addr: str, now: float) -> None:  # fmt: skip
        """A public path: charged to the token it presents, else to an anonymous bucket.

        Token-less ``/health`` has a bucket of its own per address, so a flood of
        the other public paths (the page, the docs) cannot use it up; with a valid
        token every public path is charged to that token alone.
        """
        limits = state.limits
        try:
            p: Principal | None = state.tokens.check(bearer(headers.get("authorization")))
        except AuthError:
            p = None  # a public path needs no token: a bad one is the same as none
        if p is not None:
            bucket, who, key = limits.rest[p.name], p.name, p.name
        elif scope["path"] == "/health":
            bucket, who, key = limits.health[addr], addr, ANON_POOL
        else:
            bucket, who, key = limits.anon[addr], addr, ANON_POOL
        if not bucket.allow(now):
            limits.count("rate_limited")
            await _refuse(send, scope, receive, 429, "rate_limited",
                          f"{who} is over {bucket.rate_per_s:g} requests per second",
                          {"Retry-After": "1"}, _hold(state))  # fmt: skip
            return
        if scope["path"] == "/health":  # cheap, and what consoles and `up` wait on
            await self.app(scope, receive, send)
            return
        if not limits.inflight.enter(key):
            await self._busy(state, scope, receive, send, who)
            return
        try:
            await self.app(scope, receive, send)
        finally:
            limits.inflight.leave(key)

    async def _busy(self, state: Any, scope: Scope, receive: Receive, send: Send,
                    who: str) -> None:  # fmt: skip
        state.limits.count("too_many_inflight")
        await _refuse(send, scope, receive, 429, "too_many_inflight",
                      f"{who} has {state.limits.inflight.bound} requests being served; "
                      "wait for their answers", {"Retry-After": "1"}, _hold(state))  # fmt: skip

    async def _authenticate(self, state: Any, scope: Scope, receive: Receive, send: Send,
                            headers: dict[str, str], addr: str,
                            now: float) -> Principal | None:  # fmt: skip
        limits = state.limits
        try:
            p: Principal = state.tokens.check(bearer(headers.get("authorization")))
        except AuthError as err:
            # A valid token is never locked out (consoles share addresses); failures
            # past the address's budget get 429 and a closed connection instead of 401.
            fails = limits.auth_fail[addr]
            if fails.empty(now):
                limits.count("auth_rate_limited")
                await _refuse(send, scope, receive, 429, "auth_rate_limited",
                              f"too many failed authentications from {addr}; "
                              f"at most {limits.auth_fail.rate_per_s:g} per second",
                              {"Retry-After": "1", "Connection": "close"})  # fmt: skip
                return None
            fails.charge(now, 1.0)
            limits.count(err.code)
            await _refuse(send, scope, receive, err.status, err.code, err.detail,
                          {"WWW-Authenticate": "Bearer"})  # fmt: skip
            return None
        if not limits.rest[p.name].allow(now):
            limits.count("rate_limited")
            await _refuse(send, scope, receive, 429, "rate_limited",
                          f"{p.name} is over {limits.rest.rate_per_s:g} requests per second",
                          {"Retry-After": "1"}, _hold(state))  # fmt: skip
            return None
        return p

    async def _read_body(self, state: Any, scope: Scope, receive: Receive, send: Send,
                         headers: dict[str, str], p: Principal,
                         now: float) -> bytes | None:  # fmt: skip
        limits = state.limits
        declared = headers.get("content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.limit:
            limits.count("too_large")
            await _refuse(send, scope, receive, 413, "too_large",
                          f"body of {int(declared)} bytes; the limit is {self.limit}",
                          {"Connection": "close"})  # fmt: skip
            return None
        chunks: list[bytes] = []
        size = 0
        more = True
        while more:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return None
            chunk = msg.get("body", b"")
            size += len(chunk)
            if size > self.limit:
                limits.count("too_large")
                await _refuse(send, scope, receive, 413, "too_large",
                              f"body over {self.limit} bytes (stopped reading at {size})",
                              {"Connection": "close"})  # fmt: skip
                return None
            chunks.append(chunk)
            more = bool(msg.get("more_body", False))
        body = b"".join(chunks)
        if body and not limits.bytes[p.name].allow(now, len(body)):
            limits.count("bytes_rate_limited")
            await _refuse(send, scope, receive, 429, "bytes_rate_limited",
                          f"{p.name} is over {limits.bytes.rate_per_s:g} bytes per second",
                          {"Retry-After": "1"}, _hold(state))  # fmt: skip
            return None
        return body


ANON_POOL = "(anonymous)"
"""The in-flight pool of every token-less request (not a token name: those are ids)."""


class Inflight:
    """Requests being served per key (a token name, or :data:`ANON_POOL`), each bounded."""

    def __init__(self, bound: int) -> None:
        self.bound = bound
        self.held: dict[str, int] = {}

    def enter(self, key: str) -> bool:
        """Count one more request of ``key``; False (nothing counted) if it is at its bound."""
        n = self.held.get(key, 0)
        if n >= self.bound:
            return False
        self.held[key] = n + 1
        return True

    def leave(self, key: str) -> None:
        n = self.held.get(key, 1) - 1
        if n > 0:
            self.held[key] = n
        else:
            self.held.pop(key, None)


def _has_body(headers: dict[str, str]) -> bool:
    length = headers.get("content-length", "0").strip()
    return "transfer-encoding" in headers or length not in ("", "0")


def _closing(send: Send) -> Send:
    """A ``send`` that adds ``connection: close`` to an answer (the body is left unread)."""

    async def closing(msg: Message) -> None:
        if msg["type"] == "http.response.start":
            names = {k.lower() for k, _ in msg.get("headers", [])}
            if b"connection" not in names:
                msg = {**msg, "headers": [*msg.get("headers", []), (b"connection", b"close")]}
        await send(msg)

    return closing


def _replay(body: bytes, receive: Receive) -> Receive:
    """A ``receive`` that yields the buffered body once, then waits on the real one."""
    sent = False

    async def replay() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay
