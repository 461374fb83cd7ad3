"""How a client trusts an ``https://``/``wss://`` server: the system store, a CA file, or a pin.

Every client of the live server (``mmteleop console``, ``mmteleop scripted``,
``mmteleop token``, the consoles of ``mmteleop up``) builds its TLS context here
(docs/deployment.md, "TLS"):

- by default the system's trust store (``ssl.create_default_context``; OpenSSL's
  ``SSL_CERT_FILE``/``SSL_CERT_DIR`` apply), with host-name checking;
- ``ca_file``: only that CA bundle (a private CA, or a self-signed certificate
  itself), with host-name checking;
- ``pin_sha256``: the server certificate's SHA-256 fingerprint (hex, colons and
  case ignored; ``openssl x509 -noout -fingerprint -sha256 -in cert.pem``). The
  chain and the host name are not checked; the certificate must be exactly the
  pinned one, checked in the TLS handshake itself (before any byte of a request,
  so a token never reaches a server with another certificate).

The environment gives the same two options to every client of a process:
``MMTELEOP_CA_FILE`` and ``MMTELEOP_PIN_SHA256`` (the command-line options win).
A refused certificate surfaces as :class:`ssl.SSLCertVerificationError`;
:func:`tls_failure` turns any exception whose chain holds a TLS error into one line.
"""

from __future__ import annotations

import hashlib
import os
import re
import ssl
from dataclasses import dataclass
from pathlib import Path

from mmteleop.errors import ConfigError

CA_ENV = "MMTELEOP_CA_FILE"
PIN_ENV = "MMTELEOP_PIN_SHA256"


def fingerprint(der: bytes) -> str:
    """SHA-256 of a DER certificate, lower-case hex without separators."""
    return hashlib.sha256(der).hexdigest()


def normalise_pin(pin: str) -> str:
    """``AB:CD:...`` or ``abcd...`` -> 64 lower-case hex digits; ConfigError otherwise."""
    hexpin = re.sub(r"[\s:]", "", pin).lower()
    if not re.fullmatch(r"[0-9a-f]{64}", hexpin):
        raise ConfigError(
            f"--pin-sha256 {pin!r} is not a SHA-256 fingerprint (64 hex digits, colons allowed)"
        )
    return hexpin


def _check_pin(der: bytes | None, pin: str) -> None:
    got = fingerprint(der) if der else "none"
    if got != pin:
        raise ssl.SSLCertVerificationError(
            1, f"certificate fingerprint sha256 {got} is not the pinned {pin}"
        )


def _pinned_classes(pin: str) -> tuple[type[ssl.SSLObject], type[ssl.SSLSocket]]:
    """SSL object/socket classes that check the pin as soon as the handshake is done."""

    class PinnedObject(ssl.SSLObject):  # asyncio, anyio (memory BIOs)
        def do_handshake(self) -> None:
            super().do_handshake()
            _check_pin(self.getpeercert(binary_form=True), pin)

    class PinnedSocket(ssl.SSLSocket):  # blocking sockets (httpx's sync client)
        def do_handshake(self, block: bool = False) -> None:
            super().do_handshake(block)
            _check_pin(self.getpeercert(binary_form=True), pin)

    return PinnedObject, PinnedSocket


@dataclass(frozen=True)
class Trust:
    """Which server certificates a client accepts (see the module doc)."""

    ca_file: Path | None = None
    pin_sha256: str | None = None

    @classmethod
    def of(cls, ca_file: Path | str | None = None, pin_sha256: str | None = None) -> Trust:
        """From options, each falling back to its environment variable."""
        ca = ca_file or os.environ.get(CA_ENV) or None
        pin = pin_sha256 or os.environ.get(PIN_ENV) or None
        if ca and pin:
            raise ConfigError("give --ca-file or --pin-sha256, not both")
        return cls(Path(ca) if ca else None, normalise_pin(pin) if pin else None)

    @property
    def custom(self) -> bool:
        """Whether a CA file or a pin is set (not the system store)."""
        return self.ca_file is not None or self.pin_sha256 is not None

    def context(self) -> ssl.SSLContext:
        """The client's TLS context (TLS 1.2 or later)."""
        if self.pin_sha256 is not None:
            ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
            ctx.check_hostname = False
            ctx.verify_mode = ssl.CERT_NONE  # the pin is checked instead, in the handshake
            ctx.sslobject_class, ctx.sslsocket_class = _pinned_classes(self.pin_sha256)
        elif self.ca_file is not None:
            try:
                ctx = ssl.create_default_context(cafile=str(self.ca_file))
            except (OSError, ssl.SSLError) as err:
                raise ConfigError(f"--ca-file {self.ca_file}: cannot load it: {err}") from None
        else:
            ctx = ssl.create_default_context()
        ctx.minimum_version = ssl.TLSVersion.TLSv1_2
        return ctx

    def for_url(self, url: str) -> ssl.SSLContext | None:
        """The context for ``url`` (None for ``http://``; a CA or pin given for a
        plain-text URL is a mistake, refused rather than ignored)."""
        if url.startswith(("https://", "wss://")):
            return self.context()
        if self.custom:
            raise ConfigError(
                f"--ca-file/--pin-sha256 given but {url} is not https://: "
                "the connection would not be encrypted"
            )
        return None


def tls_failure(err: BaseException) -> str | None:
    """One line describing the TLS error in ``err``'s chain, or None if there is none."""
    seen: set[int] = set()
    e: BaseException | None = err
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, ssl.SSLCertVerificationError):
            why = getattr(e, "verify_message", None) or (e.args[1] if len(e.args) > 1 else e)
            return f"the server's TLS certificate was refused: {why}"
        if isinstance(e, ssl.SSLError):
            return f"TLS handshake failed: {e.reason or e}"
        e = e.__cause__ or e.__context__
    return None
