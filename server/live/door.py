"""The server's HTTP door below the app: read deadlines and connection pools.

uvicorn's HTTP protocols have no header or body read timeout: a client that sends
its request line a byte a second, or declares a longer ``Content-Length`` than it
sends, holds its connection for ever, and after an early answer (a 401 on an
upload) the rest of the body is read and discarded. :class:`DoorProtocol` is a
subclass of uvicorn's httptools protocol (the one ``uvicorn[standard]`` picks)
passed to ``uvicorn.Config(http=...)`` by :func:`door_protocol`; it adds

- a **header deadline**: from the moment a connection opens, or the first byte of
  a request arrives, its headers must be complete within ``header_timeout_s``;
- a **body deadline**: the whole body must have arrived within ``body_timeout_s``
  of the headers;
- on a missed deadline: ``408`` (if nothing was answered yet) and the connection
  closed;
- **no draining**: when the answer is sent before the request's body has been read
  to its end, the connection is closed (``connection: close``), not read on;
- **connection pools**: once its headers are in, a connection counts against the
  bearer token it presents (``max_connections_per_token``), or, without one,
  against the one anonymous pool (``max_anon_connections``); a connection over
  its pool's bound gets ``429`` and is closed. WebSocket upgrades leave the pools
  (``/ws`` authenticates by its first frame, within ``auth_timeout_s``).

docs/live_server.md ("The door") says why the seam is here. Nothing in this
module knows tokens: the pools are keyed by what the client presents; whether it
is valid is the app's :class:`~mmteleop.server.live.gate.Gate`'s business (an unknown
token gets 401, and the connection is closed with it).
"""

from __future__ import annotations

import asyncio
import hashlib
import json
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

if TYPE_CHECKING:
    from mmteleop.server.live.settings import Settings

ANON = "anonymous"
"""The pool of connections that present no bearer token."""


@dataclass
class DoorLimits:
    """The door's bounds, and what one server's connections hold (shared by them).

    Attributes:
        header_timeout_s: time for a request's headers, from the connection's
            opening or the request's first byte [s].
        body_timeout_s: time for a request's body, from its headers [s].
        max_connections_per_token: open connections presenting one bearer token.
        max_anon_connections: open connections presenting none (all of them).
    """

    header_timeout_s: float = 10.0
    body_timeout_s: float = 20.0
    max_connections_per_token: int = 32
    max_anon_connections: int = 128
    open: dict[str, int] = field(default_factory=dict)  # pool -> connections in it
    counts: dict[str, int] = field(default_factory=dict)  # what the door refused or closed

    def __post_init__(self) -> None:
        for name in ("header_timeout_s", "body_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0 s, got {getattr(self, name)!r}")
        for name in ("max_connections_per_token", "max_anon_connections"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)!r}")

    def count(self, what: str) -> None:
        self.counts[what] = self.counts.get(what, 0) + 1

    def bound(self, pool: str) -> int:
        return self.max_anon_connections if pool == ANON else self.max_connections_per_token


def pool_of(headers: list[tuple[bytes, bytes]]) -> str:
    """The pool a request's connection counts in: a digest of its bearer token, or ANON."""
    for name, value in headers:
        if name == b"authorization":
            scheme, _, tok = value.partition(b" ")
            if scheme.lower() == b"bearer" and tok.strip():
                return "token:" + hashlib.sha256(tok.strip()).hexdigest()[:16]
    return ANON


def _timed_out(what: str, limit_s: float) -> bytes:
    """A raw 408 answer (written by the protocol: no app call is under way)."""
    body = json.dumps({"code": f"{what}_timeout",
                       "detail": f"the request's {what} took over {limit_s:g} s"}).encode()
    return b"".join([
        b"HTTP/1.1 408 Request Timeout\r\n",
        b"content-type: application/json\r\n",
        b"content-length: %d\r\n" % len(body),
        b"connection: close\r\n\r\n",
        body,
    ])  # fmt: skip


async def _over_pool(scope: Any, receive: Any, send: Any) -> None:
    """The ASGI answer to a connection over its pool's bound (429, closed)."""
    detail = b'{"code": "too_many_connections", "detail": "too many open connections ' \
             b'for this token (or for clients without one)"}'  # fmt: skip
    await send({"type": "http.response.start", "status": 429,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(detail)).encode()),
                            (b"retry-after", b"1"), (b"connection", b"close")]})  # fmt: skip
    await send({"type": "http.response.body", "body": detail, "more_body": False})


class DoorProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol with read deadlines, no draining and connection pools.

    Use :func:`door_protocol` to get a subclass bound to one server's
    :class:`DoorLimits`.
    """

    limits: DoorLimits = DoorLimits()

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._deadline: asyncio.TimerHandle | None = None
        self._pool: str | None = None

    # -- deadlines ------------------------------------------------------------------
    def _arm(self, timeout_s: float, what: str) -> None:
        self._disarm()
        self._deadline = self.loop.call_later(timeout_s, self._expired, what)

    def _disarm(self) -> None:
        if self._deadline is not None:
            self._deadline.cancel()
            self._deadline = None

    def _expired(self, what: str) -> None:
        self._deadline = None
        if self.transport is None or self.transport.is_closing():
            return
        self.limits.count(f"{what}_timeout")
        cycle = self.cycle
        if cycle is None or not cycle.response_started:
            lim = self.limits
            limit_s = lim.header_timeout_s if what == "header" else lim.body_timeout_s
            self.transport.write(_timed_out(what, limit_s))
        if cycle is not None:
            cycle.keep_alive = False
        self.transport.close()

    # -- pools ----------------------------------------------------------------------
    def _join(self, pool: str) -> bool:
        """Count this connection in ``pool``; False if the pool is full."""
        if self._pool == pool:
            return True
        self._leave()
        held = self.limits.open.get(pool, 0)
        if held >= self.limits.bound(pool):
            self.limits.count("too_many_connections")
            return False
        self.limits.open[pool] = held + 1
        self._pool = pool
        return True

    def _leave(self) -> None:
        if self._pool is not None:
            left = self.limits.open.get(self._pool, 1) - 1
            if left > 0:
                self.limits.open[self._pool] = left
            else:
                self.limits.open.pop(self._pool, None)
            self._pool = None

    # -- uvicorn's hooks ------------------------------------------------------------
    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm(self.limits.header_timeout_s, "header")

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        self._leave()
        super().connection_lost(exc)

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._arm(self.limits.header_timeout_s, "header")

    def on_headers_complete(self) -> None:
        self._arm(self.limits.body_timeout_s, "body")
        if self.parser.should_upgrade() and self._should_upgrade():
            super().on_headers_complete()
            return
        if self._join(pool_of(self.headers)):
            super().on_headers_complete()
            return
        app, self.app = self.app, _over_pool  # uvicorn's own pattern for limit_concurrency
        try:
            super().on_headers_complete()
        finally:
            self.app = app

    def on_message_complete(self) -> None:
        self._disarm()
        super().on_message_complete()

    def handle_websocket_upgrade(self) -> None:
        self._disarm()
        self._leave()
        super().handle_websocket_upgrade()

    def on_response_complete(self) -> None:
        cycle = self.cycle
        if cycle is not None and cycle.more_body and not self.transport.is_closing():
            # Answered before the body was read to its end (401, 413, 429): close, do
            # not read the rest only to discard it.
            self.limits.count("closed_unread_body")
            self._disarm()
            self.transport.close()
            return
        super().on_response_complete()


def door_protocol(limits: DoorLimits) -> type[DoorProtocol]:
    """A :class:`DoorProtocol` subclass bound to ``limits`` (for ``uvicorn.Config(http=)``)."""
    return type("BoundDoorProtocol", (DoorProtocol,), {"limits": limits})


def limits_of(settings: Settings) -> DoorLimits:
    """The door's bounds from the server's settings."""
    return DoorLimits(
        header_timeout_s=settings.header_timeout_s,
        body_timeout_s=settings.body_timeout_s,
        max_connections_per_token=settings.max_connections_per_token,
        max_anon_connections=settings.max_anon_connections,
    )
