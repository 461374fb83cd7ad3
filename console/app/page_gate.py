"""The console page's gate: only the operator's own browser may open its WebSocket.

Why and how: docs/security.md, section "Console pages". In short, a console page is
served by viser, which checks neither ``Origin`` nor ``Host`` and has no secret, so
any web page the operator visits could open the console's WebSocket (cross-site
WebSocket hijacking, or DNS rebinding with a ``Host`` of its own) and drive the arm.
The gate runs first in the handshake of every HTTP request and WebSocket upgrade on
the console's port, before viser sees the request:

1. ``Host`` must be one this console serves (:func:`allowed_netlocs`: the bind
   address and the loopback names for a loopback bind, plus a configured list);
2. an ``Origin``, when the client sends one (browsers always do on a WebSocket),
   must be ``http://`` or ``https://`` one of those, or a configured origin;
3. the path must begin with the session secret, ``/k/<secret>/`` (compared in
   constant time), for the page and its WebSocket alike: the printed URL is
   ``http://127.0.0.1:8081/k/<secret>/``, and viser's client opens its WebSocket to
   the page's own address (``ws://127.0.0.1:8081/k/<secret>``). A browser sends a
   URL's path only to that URL's host and port (never to another port, as it does
   cookies), and the page's responses forbid referrers and framing, so no other site
   and no other local listener learns it.

A refused request gets an HTTP error (403 foreign ``Host``/``Origin``, 401 no or a
wrong secret) instead of the upgrade: no scene and no GUI id is ever sent to it.

:class:`PageGate` only decides (no I/O, no clock); :func:`gated_viser_server` wires
it into the viser server's handshake.
"""

from __future__ import annotations

import dataclasses
import hmac
import inspect
import os
import secrets
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlsplit

from mmteleop.errors import ConfigError
from mmteleop.hosts import allowed_netlocs, parse_allowed

KEY_PATH = "/k/"  # the printed URL's path: /k/<secret>/ (the page and its WebSocket)
ORIGINS_ENV = "MMTELEOP_CONSOLE_ORIGINS"  # extra allowed origins / hosts, comma-separated
# On viser's own responses: no other page may frame the console (clickjacking), and no
# request the page makes tells another site its address (which holds the secret).
PAGE_HEADERS = (
    ("X-Frame-Options", "DENY"),
    ("Content-Security-Policy", "frame-ancestors 'none'"),
    ("Referrer-Policy", "no-referrer"),
)


@dataclass(frozen=True)
class Answer:
    """The gate's own answer to a request (instead of viser's)."""

    status: int
    reason: str
    headers: tuple[tuple[str, str], ...]
    body: bytes


def env_allowed(environ: Mapping[str, str] | None = None) -> tuple[str, ...]:
    """The extras in ``MMTELEOP_CONSOLE_ORIGINS`` (comma-separated)."""
    env = os.environ if environ is None else environ
    return tuple(x.strip() for x in env.get(ORIGINS_ENV, "").split(",") if x.strip())


def _header(headers: Mapping[str, str] | Iterable[tuple[str, str]], name: str) -> list[str]:
    items = headers.items() if isinstance(headers, Mapping) else headers
    return [v for k, v in items if k.lower() == name]


def _text(status: int, reason: str, msg: str, extra: tuple[tuple[str, str], ...] = ()) -> Answer:
    headers = (
        ("Content-Type", "text/plain; charset=utf-8"),
        ("Cache-Control", "no-store"),
        *extra,
    )
    return Answer(status, reason, headers, (msg + "\n").encode())


@dataclass
class PageGate:
    """Decides who may load a console page and open its WebSocket (module doc).

    Args:
        bind_host: the console's bind address (the printed URL's host).
        allowed: extra origins / hosts (:func:`parse_allowed`), e.g. a proxy's.
        secret: the session secret (default: 32 random bytes, URL-safe).
    """

    bind_host: str
    allowed: tuple[str, ...] = ()
    secret: str = field(default_factory=lambda: secrets.token_urlsafe(32))
    refused: int = 0  # requests refused so far (for tests and the log)

    def __post_init__(self) -> None:
        if len(self.secret) < 16:
            raise ConfigError("the console page secret must be at least 16 characters")
        self._extra_hosts, self._extra_origins = parse_allowed(self.allowed)

    def url_path(self) -> str:
        """The printed URL's path, which carries the secret: ``/k/<secret>/``."""
        return f"{KEY_PATH}{self.secret}/"

    def viser_path(self, path: str) -> str:
        """What viser is asked for once the gate let ``path`` in: the key's prefix cut
        off (``/k/<secret>/x?q`` -> ``/x?q``)."""
        split = urlsplit(path)
        rest = split.path[len(KEY_PATH) + len(self.secret):]
        return (rest if rest.startswith("/") else "/" + rest) + (
            f"?{split.query}" if split.query else ""
        )

    def hosts(self, port: int) -> frozenset[str]:
        return allowed_netlocs(self.bind_host, port) | self._extra_hosts

    def origins(self, port: int) -> frozenset[str]:
        own = {f"http://{h}" for h in allowed_netlocs(self.bind_host, port)}
        return frozenset(own) | self._extra_origins

    def _matches(self, given: str) -> bool:
        return hmac.compare_digest(given.encode(), self.secret.encode())

    def check(
        self, path: str, headers: Mapping[str, str] | Iterable[tuple[str, str]], port: int
    ) -> Answer | None:
        """The gate's answer to a GET of ``path`` on ``port``, or None: pass to viser.

        ``headers`` are the request's (any case; repeated ones as pairs).
        """
        answer = self._check(path, list(headers.items() if isinstance(headers, Mapping)
                                         else headers), port)  # fmt: skip
        if answer is not None and answer.status >= 400:
            self.refused += 1
        return answer

    def _check(self, path: str, headers: list[tuple[str, str]], port: int) -> Answer | None:
        host = _header(headers, "host")
        if len(host) != 1 or host[0].strip().lower() not in self.hosts(port):
            shown = host[0] if len(host) == 1 else f"{len(host)} Host headers"
            return _text(
                403,
                "Forbidden",
                f"Host {shown!r} is not one this console serves; add it to "
                f"{ORIGINS_ENV} (or --console-origin) if it is a proxy's",
            )
        origin = _header(headers, "origin")
        if len(origin) > 1 or (origin and origin[0].strip().lower() not in self.origins(port)):
            return _text(
                403,
                "Forbidden",
                f"Origin {origin[0] if origin else ''!r} may not use this console; add it to "
                f"{ORIGINS_ENV} (or --console-origin) if it is a proxy's",
            )
        upgrade = any(v.strip().lower() == "websocket" for v in _header(headers, "upgrade"))
        what = "WebSocket" if upgrade else "page"
        given = urlsplit(path).path
        if not given.startswith(KEY_PATH):
            return _text(
                401, "Unauthorized", f"this console's {what} needs its session key: open the "
                "URL that mmteleop printed for this console (it holds /k/<key>/)",
            )  # fmt: skip
        key, _, _rest = given[len(KEY_PATH):].partition("/")
        if not self._matches(key):
            return _text(
                401, "Unauthorized", "wrong session key: open the URL that mmteleop printed "
                "for this console (a restarted console has a new one)",
            )  # fmt: skip
        return None  # the page, its files and its WebSocket (viser_path: what viser sees)


# -- the seam into viser -------------------------------------------------------------------
_install_lock = threading.Lock()


@contextmanager
def _gating_websockets_serve(gate: PageGate) -> Iterator[list[int]]:
    """While the block runs, viser's ``websockets.asyncio.server.serve`` calls get the
    gate in front of their ``process_request``; yields the count of gated calls.

    Only calls whose handler is viser's own (``viser.infra``) are gated; any other
    caller in the process passes through unchanged. Constructions are serialized.
    """
    import websockets.asyncio.server as wss
    from websockets.datastructures import Headers
    from websockets.http11 import Request, Response

    real = wss.serve
    calls: list[int] = []

    def respond(a: Answer) -> Response:
        return Response(a.status, a.reason, Headers(list(a.headers)), a.body)

    def serve(handler: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        if not getattr(handler, "__module__", "").startswith("viser."):
            return real(handler, *args, **kwargs)
        inner = kwargs.get("process_request")

        async def process_request(connection: Any, request: Request) -> Response | None:
            port = int(connection.local_address[1])
            answer = gate.check(request.path, list(request.headers.raw_items()), port)
            if answer is not None:
                return respond(answer)
            if inner is None:
                return None
            out = inner(connection, dataclasses.replace(request, path=gate.viser_path(
                request.path)))  # fmt: skip
            if inspect.isawaitable(out):
                out = await out
            if isinstance(out, Response):  # viser's page: no framing, no referrer
                for k, v in PAGE_HEADERS:
                    out.headers[k] = v
            return out

        kwargs["process_request"] = process_request
        calls.append(1)
        return real(handler, *args, **kwargs)

    with _install_lock:
        wss.serve = serve  # type: ignore[assignment,misc]
        try:
            yield calls
        finally:
            wss.serve = real  # type: ignore[misc]


def gated_viser_server(gate: PageGate, **kwargs: Any) -> Any:
    """A :class:`viser.ViserServer` (``kwargs``) whose every request passes ``gate`` first.

    viser has no hook for its handshake; it builds its server with
    ``websockets.asyncio.server.serve(..., process_request=...)`` (its static files)
    inside ``ViserServer()``, so the gate is put in front of that ``process_request``
    for the construction's duration (docs/security.md, "Console pages").

    viser's own banner (its address without the key, which only leads to a 401) is
    swallowed: the caller prints the URL that works (``ConsoleApp.url``).

    Raises:
        ConfigError: viser started its server without passing through the gate (a
            viser version that serves differently): the page is not served ungated.
    """
    import rich
    import viser

    with _gating_websockets_serve(gate) as calls, rich.get_console().capture():
        srv = viser.ViserServer(**kwargs)
    if not calls:
        srv.stop()
        raise ConfigError(
            f"viser {viser.__version__} did not start its server through "
            "websockets.asyncio.server.serve: the console page cannot be gated, so it is "
            "not served (see docs/security.md, 'Console pages')"
        )
    return srv
