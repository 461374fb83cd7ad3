"""The Origin gate in front of the live Foxglove stream (docs/security.md, "Foxglove stream").

Why a front
-----------
foxglove-sdk's WebSocket server (0.30) has no hook into its handshake: its
``ServerListener`` hears about subscriptions, never about who connects, and a
``Client`` carries only an id. So the stream is served in two pieces:

* the **front** (this module) listens on the ``--foxglove`` port. It reads each
  connection's HTTP upgrade request (parsed with h11, at most
  :data:`HEAD_MAX_BYTES`, within :data:`HEAD_TIMEOUT_S`), checks its ``Origin``
  header against the allow-list (:class:`OriginPolicy`) and either answers
  ``403 Forbidden`` and closes, before a single byte reaches the SDK, or forwards
  the request unchanged and then copies bytes both ways;
* the **inner** SDK server listens on another loopback port and speaks only TLS,
  with a certificate and key made at start (:func:`ephemeral_tls`) that never
  leave the process. The front connects to it trusting only that certificate. A
  browser page that finds the inner port cannot complete a handshake with it
  (the certificate is not trusted, and a plain ``ws://`` request is not TLS), so
  the front is the only way in.

Browsers always send ``Origin`` on a WebSocket handshake (RFC 6455, section 4.1)
and a page cannot forge it, so an allow-list of origins decides which pages may
read the stream. A connection without ``Origin`` is not a browser page: it is a
native program on this machine or one that can reach the bind address, and is
accepted unless ``foxglove_allow_no_origin`` is off. ``Origin: null`` (sandboxed
frames, ``file:`` pages) is refused unless listed.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime
import ipaddress
import logging
import socket
import ssl
import threading
from collections.abc import Iterable
from concurrent.futures import Future
from dataclasses import dataclass
from urllib.parse import urlsplit

import h11
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from mmteleop.errors import ConfigError

__all__ = [
    "HEAD_MAX_BYTES",
    "HEAD_TIMEOUT_S",
    "MAX_CONNECTIONS",
    "FoxgloveFront",
    "OriginPolicy",
    "ephemeral_tls",
]

log = logging.getLogger(__name__)

HEAD_MAX_BYTES = 16 * 1024
"""Largest upgrade request head accepted [bytes]."""

HEAD_TIMEOUT_S = 10.0
"""Time a client has to send its upgrade request [s]."""

MAX_CONNECTIONS = 64
"""Most connections through the front at once (more are answered 503)."""

_CHUNK = 64 * 1024
_QUICKACK: int | None = getattr(socket, "TCP_QUICKACK", None)  # Linux only


@dataclass(frozen=True)
class OriginPolicy:
    """Which ``Origin`` values may open the stream.

    Args:
        allowed: Origins as ``scheme://host[:port]``, exact, or ``scheme://host:*``
            for any port of that host (and none).
        allow_missing: Accept a request without an ``Origin`` header (not a browser).

    Raises:
        ConfigError: an entry is not of that form (the entry is named).
    """

    allowed: tuple[str, ...]
    allow_missing: bool = True

    def __post_init__(self) -> None:
        for entry in self.allowed:
            if entry == "null":
                continue
            base = entry[:-2] if entry.endswith(":*") else entry
            parts = urlsplit(base)
            if parts.scheme not in ("http", "https") or not parts.hostname or (
                parts.path or parts.query or parts.fragment or parts.username
            ):  # fmt: skip
                raise ConfigError(
                    f"foxglove_origins: {entry!r} is not an origin "
                    "(scheme://host[:port] or scheme://host:*)"
                )

    @classmethod
    def of(cls, allowed: Iterable[str], allow_missing: bool = True) -> OriginPolicy:
        return cls(tuple(allowed), allow_missing)

    def allows(self, origin: str | None) -> bool:
        """Whether a handshake with this ``Origin`` (None: no header) may go on."""
        if origin is None:
            return self.allow_missing
        origin = origin.strip()
        for entry in self.allowed:
            if entry.endswith(":*"):
                base = entry[:-2]
                if origin == base:
                    return True
                head, sep, port = origin.rpartition(":")
                if sep and head == base and port.isdigit():
                    return True
            elif origin == entry:
                return True
        return False


def ephemeral_tls(host: str = "127.0.0.1") -> tuple[bytes, bytes]:
    """A fresh self-signed certificate for ``host`` (an IP) and its PKCS#8 key, in PEM.

    Made at every start and kept in memory: only the front trusts it.
    """
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "mmteleop foxglove inner")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=3650))
        .add_extension(
            x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address(host))]),
            critical=False,
        )
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .sign(key, hashes.SHA256())
    )
    key_pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    return cert.public_bytes(serialization.Encoding.PEM), key_pem


def _answer(status: int, reason: str, text: str) -> bytes:
    body = (text + "\n").encode()
    head = (
        f"HTTP/1.1 {status} {reason}\r\nContent-Type: text/plain; charset=utf-8\r\n"
        f"Content-Length: {len(body)}\r\nConnection: close\r\n\r\n"
    )
    return head.encode() + body


def _origin_of(head: bytes) -> tuple[str | None, str | None]:
    """(Origin or None, None) of a request head, or (None, why it is malformed)."""
    conn = h11.Connection(h11.SERVER, max_incomplete_event_size=HEAD_MAX_BYTES)
    conn.receive_data(head)
    try:
        event = conn.next_event()
    except h11.RemoteProtocolError as err:
        return None, f"malformed request: {err}"
    if not isinstance(event, h11.Request):
        return None, "malformed request: incomplete head"
    origins = [v.decode("latin-1") for k, v in event.headers if k == b"origin"]
    if len(origins) > 1:
        return None, "more than one Origin header"
    return (origins[0] if origins else None), None


class FoxgloveFront:
    """The front on ``host:port`` that forwards allowed handshakes to the inner server.

    Runs its own event loop in a daemon thread (the server's loop pays nothing).

    Args:
        host: Bind address of the stream (what clients connect to).
        port: Its port (0: any free one; see :attr:`port`).
        inner_port: The inner SDK server's port on 127.0.0.1.
        inner_cert: The inner server's certificate (PEM), the only one trusted.
        policy: Which origins may connect.

    Raises:
        ConfigError: the front cannot listen on ``host:port`` (e.g. in use).
    """

    def __init__(self, host: str, port: int, inner_port: int, inner_cert: bytes,
                 policy: OriginPolicy) -> None:  # fmt: skip
        self.policy = policy
        self.inner_port = inner_port
        self.refused = 0
        self.accepted = 0
        self._open = 0
        self._warned: set[str | None] = set()
        self._ssl = ssl.create_default_context(cadata=inner_cert.decode())
        self._loop = asyncio.new_event_loop()
        self._server: asyncio.Server | None = None
        started: Future[int] = Future()
        self._thread = threading.Thread(target=self._run, args=(host, port, started),
                                        name="mmteleop-foxglove-front", daemon=True)  # fmt: skip
        self._thread.start()
        try:
            self.port = started.result(timeout=10.0)
        except OSError as err:
            self._thread.join(5.0)
            raise ConfigError(f"--foxglove {host}:{port}: cannot start the server: {err}") from None

    def _run(self, host: str, port: int, started: Future[int]) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._server = self._loop.run_until_complete(
                asyncio.start_server(self._handle, host, port, limit=HEAD_MAX_BYTES)
            )
        except OSError as err:
            started.set_exception(err)
            self._loop.close()
            return
        started.set_result(int(self._server.sockets[0].getsockname()[1]))
        try:
            self._loop.run_forever()
        finally:
            self._server.close()
            self._loop.run_until_complete(self._server.wait_closed())
            tasks = [t for t in asyncio.all_tasks(self._loop) if not t.done()]
            for t in tasks:
                t.cancel()
            self._loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))
            self._loop.close()

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            if self._open >= MAX_CONNECTIONS:
                writer.write(_answer(503, "Service Unavailable", "too many connections"))
                return
            self._open += 1
            try:
                await self._serve(reader, writer)
            finally:
                self._open -= 1
        except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, TimeoutError):
            pass
        finally:
            with contextlib.suppress(OSError, RuntimeError):
                writer.close()

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), HEAD_TIMEOUT_S)
        except asyncio.LimitOverrunError:
            writer.write(_answer(431, "Request Header Fields Too Large", "request head too large"))
            return
        origin, bad = _origin_of(head)
        if bad is not None:
            self.refused += 1
            writer.write(_answer(400, "Bad Request", bad))
            return
        if not self.policy.allows(origin):
            self.refused += 1
            why = ("a connection without Origin is not allowed" if origin is None else
                   f"origin {origin!r} is not allowed on the Foxglove stream "
                   "(settings: foxglove_origins)")  # fmt: skip
            if origin not in self._warned and len(self._warned) < 100:  # once per origin
                self._warned.add(origin)
                log.warning("Foxglove stream: refused a handshake: %s", why)
            writer.write(_answer(403, "Forbidden", why))
            await writer.drain()
            return
        inner_r, inner_w = await asyncio.open_connection(
            "127.0.0.1", self.inner_port, ssl=self._ssl, server_hostname="127.0.0.1"
        )
        self.accepted += 1
        try:
            inner_w.write(head)
            inner_sock = inner_w.get_extra_info("socket")
            await asyncio.gather(self._pipe(reader, inner_w),
                                 self._pipe(inner_r, writer, inner_sock))  # fmt: skip
        finally:
            with contextlib.suppress(OSError, RuntimeError):
                inner_w.close()

    @staticmethod
    async def _pipe(src: asyncio.StreamReader, dst: asyncio.StreamWriter,
                    ack: socket.socket | None = None) -> None:  # fmt: skip
        """Copy ``src`` to ``dst`` until EOF; ``ack``: the socket ``src`` reads, to ACK at once.

        The SDK's server does not set TCP_NODELAY, so its small TLS records wait for
        our ACK, which Linux delays by up to 40 ms: a handshake through the front took
        50 ms instead of 3. TCP_QUICKACK before each read (it does not stick) avoids that.
        """
        try:
            while True:
                if ack is not None and _QUICKACK is not None:
                    with contextlib.suppress(OSError):
                        ack.setsockopt(socket.IPPROTO_TCP, _QUICKACK, 1)
                data = await src.read(_CHUNK)
                if not data:
                    break
                dst.write(data)
                await dst.drain()
        except (OSError, ssl.SSLError):
            pass
        finally:
            with contextlib.suppress(OSError, RuntimeError, ssl.SSLError):
                if dst.can_write_eof():
                    dst.write_eof()
                else:
                    dst.close()

    def stop(self) -> None:
        """Stop listening and close every connection through the front."""
        if self._loop.is_running():
            self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(10.0)
