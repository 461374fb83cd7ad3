"""Which ``Host`` values a listener answers to, and which ``Origin`` values may call it.

One rule for every socket that can act (the console pages, the mediation server):
a ``Host`` the listener does not serve is a page of another site reaching it under a
name of its own (DNS rebinding), and refused. docs/security.md says where each
listener applies it.
"""

from __future__ import annotations

import functools
import ipaddress
from collections.abc import Iterable
from urllib.parse import urlsplit

from mmteleop.errors import ConfigError

WILDCARD_BINDS = ("", "0.0.0.0", "::")


def netloc(host: str, port: int | None) -> str:
    """``host:port`` as a ``Host`` header spells it (IPv6 in brackets), lower case."""
    h = host.strip().lower()
    if ":" in h and not h.startswith("["):
        h = f"[{h}]"
    return h if port is None else f"{h}:{port}"


def is_loopback_name(host: str) -> bool:
    """``localhost``, or an address in 127.0.0.0/8 or ``::1`` (brackets allowed)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def parse_allowed(entries: Iterable[str], what: str = "allowed console origin"
                  ) -> tuple[frozenset[str], frozenset[str]]:  # fmt: skip
    """Configured extras -> (allowed ``Host`` values, allowed ``Origin`` values).

    An entry is an origin (``https://console.example.org``, ``http://10.0.0.5:8081``):
    that origin and its ``host[:port]`` as ``Host``; or a bare ``host[:port]``: that
    ``Host`` and both its ``http://`` and ``https://`` origins.

    Raises:
        ConfigError: an entry with a path, query, credentials or no host (named).
    """
    hosts: set[str] = set()
    origins: set[str] = set()
    for raw in entries:
        entry = raw.strip()
        if not entry:
            continue
        has_scheme = "://" in entry
        u = urlsplit(entry if has_scheme else f"http://{entry}")
        bad = (
            u.scheme not in ("http", "https")
            or not u.hostname
            or u.path not in ("", "/")
            or u.query
            or u.fragment
            or u.username is not None
            or any(c.isspace() for c in entry)
        )
        try:
            port = u.port
        except ValueError:
            bad = True
        if bad:
            raise ConfigError(
                f"{what} {raw!r} is not an origin (http[s]://host[:port]) "
                "or a host[:port]"
            )
        loc = netloc(u.hostname or "", port)
        hosts.add(loc)
        schemes = (u.scheme,) if has_scheme else ("http", "https")
        origins.update(f"{s}://{loc}" for s in schemes)
    return frozenset(hosts), frozenset(origins)


@functools.lru_cache(maxsize=64)
def allowed_netlocs(bind_host: str, port: int) -> frozenset[str]:
    """The ``Host`` values a console bound to ``bind_host``:``port`` answers to.

    A loopback bind: the bind address and ``127.0.0.1``, ``localhost``, ``[::1]``.
    A wildcard bind (``0.0.0.0``, ``::``) also serves loopback, so the same, plus
    the wildcard itself as printed; its other addresses must be configured. Any
    other bind: that address only.
    """
    names = {bind_host}
    if is_loopback_name(bind_host) or bind_host in WILDCARD_BINDS:
        names |= {"127.0.0.1", "localhost", "::1"}
    # On port 80 browsers leave the port out of Host and Origin.
    ports: tuple[int | None, ...] = (port, None) if port == 80 else (port,)
    return frozenset(netloc(h, p) for h in names for p in ports)


def host_allowed(host: str | None, bind_host: str, port: int, extra: frozenset[str]) -> bool:
    """Whether a server bound to ``bind_host``:``port`` answers a request with ``Host: host``.

    Yes for its own names (:func:`allowed_netlocs`), for ``extra`` (its names behind a
    proxy or on a network, :func:`parse_allowed`), and for a loopback name on any port
    (a tunnel or a proxy on the machine itself: no other site can give its pages such a
    name, which is what DNS rebinding needs). No without a ``Host``.
    """
    if not host:
        return False
    h = host.strip().lower()
    if h in extra or h in allowed_netlocs(bind_host, port):
        return True
    try:
        parts = urlsplit(f"//{h}")
        name, _ = parts.hostname, parts.port  # a malformed port raises
    except ValueError:
        return False
    return name is not None and is_loopback_name(name)
