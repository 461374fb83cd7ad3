"""Who is calling: operator tokens, observer tokens, WebSocket tickets, rate limits.

Rules
-----
- Every console of the scenario has one operator token; observers (read-only
  viewers) have their own. Tokens are generated per session (``secrets``), or
  fixed in the settings, and written to the token file (mode 0600) for the
  launcher. Only their SHA-256 hashes go into the session log.
- REST: ``Authorization: Bearer <token>``. WebSocket: the first frame carries the
  token, or a ticket from ``POST /auth/ticket`` (single use, short-lived). A token
  never travels in a URL, so it is never in an access log.
- Missing or unknown token: 401. A valid token acting beyond its rights (an
  observer commanding, a console acting for another): 403 with the reason.
- A supervisor may revoke a party's token while the session runs, and reissue
  one (:meth:`TokenStore.revoke`, :meth:`TokenStore.reissue`; ``POST
  /tokens/{name}/revoke`` and ``/reissue``): the old token and its tickets are
  refused from then on, and the party's sockets close (code 4401). A revoked
  party has no token until one is reissued (or the server restarts, which issues
  it a new one; the revoked token stays unknown).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
from collections import OrderedDict
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

from mmteleop.errors import MMTeleopError


class AuthError(MMTeleopError):
    """Authentication or authorization refused.

    Attributes:
        status: HTTP status (401: who are you; 403: not allowed).
        code: machine-readable reason.
    """

    def __init__(self, status: int, code: str, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.code = code
        self.detail = detail


class Role(StrEnum):
    """What a token may do."""

    OPERATOR = "operator"
    """Acts for one console of the scenario."""
    OBSERVER = "observer"
    """Reads state only; may not command, request, stop or reset."""
    SUPERVISOR = "supervisor"
    """Reads state, may press and reset any e-stop; may not command or request."""

    @property
    def noun(self) -> str:
        """The role with its article, for error texts ("an observer", "a supervisor")."""
        return ("an " if self.value[0] in "aeiou" else "a ") + self.value


@dataclass(frozen=True)
class Principal:
    """The authenticated caller."""

    name: str  # console id (operators) or observer name
    role: Role

    @property
    def console_id(self) -> str | None:
        """The console this principal acts for (None for observers)."""
        return self.name if self.role is Role.OPERATOR else None

    def require_console(self, console_id: str | None = None) -> str:
        """The caller's console; 403 for observers or when acting for another console."""
        if self.role is not Role.OPERATOR:
            raise AuthError(
                403, "observer", f"{self.name} is {self.role.noun} token and may not act"
            )
        if console_id is not None and console_id != self.name:
            raise AuthError(
                403, "other_console", f"{self.name} may not act for console {console_id}"
            )
        return self.name

    def require_safety(self) -> str:
        """The caller's name if it may press or reset an e-stop (operators, supervisors)."""
        if self.role is Role.OBSERVER:
            raise AuthError(
                403, "observer", f"{self.name} is an observer token and may not stop or reset"
            )
        return self.name


def token_hash(token: str) -> str:
    """SHA-256 hex of a token (what the log keeps)."""
    return hashlib.sha256(token.encode()).hexdigest()


class TokenStore:
    """Tokens of one session and the tickets issued from them."""

    def __init__(self, tokens: dict[str, Principal]) -> None:
        self._by_hash = {token_hash(t): p for t, p in tokens.items()}
        self.tokens = dict(tokens)
        self._tickets: dict[str, tuple[Principal, float]] = {}
        self.parties = {p.name: p for p in tokens.values()}  # revoked ones too

    def revoke(self, name: str) -> Principal:
        """Refuse ``name``'s token and its tickets from now on; the party's principal.

        Raises:
            AuthError: 404 if ``name`` is no party of this session.
        """
        p = self.parties.get(name)
        if p is None:
            raise AuthError(404, "unknown_party",
                            f"no party {name!r}; parties: {', '.join(self.parties)}")  # fmt: skip
        self.tokens = {t: q for t, q in self.tokens.items() if q.name != name}
        self._by_hash = {h: q for h, q in self._by_hash.items() if q.name != name}
        self._tickets = {k: v for k, v in self._tickets.items() if v[0].name != name}
        return p

    def reissue(self, name: str) -> str:
        """A new token for ``name`` (its old one, if any, revoked)."""
        p = self.revoke(name)
        tok = secrets.token_urlsafe(24)
        self.tokens[tok] = p
        self._by_hash[token_hash(tok)] = p
        return tok

    @classmethod
    def create(
        cls,
        consoles: list[str],
        observers: list[str],
        fixed: dict[str, str],
        reuse: dict[str, str] | None = None,
        supervisors: list[str] | None = None,
    ) -> TokenStore:
        """Tokens for ``consoles``, ``observers`` and ``supervisors``: fixed, reused or new."""
        supervisors = list(supervisors or [])
        clash = sorted(set(supervisors) & (set(consoles) | set(observers)))
        if clash:
            raise AuthError(500, "config", f"supervisor names {clash} are also consoles/observers")
        unknown = sorted(set(fixed) - set(consoles) - set(observers) - set(supervisors))
        if unknown:
            raise AuthError(
                500,
                "config",
                f"tokens given for unknown parties {unknown}; "
                f"consoles: {consoles}, observers: {observers}",
            )
        reuse = reuse or {}
        tokens: dict[str, Principal] = {}
        for name in [*consoles, *observers, *supervisors]:
            tok = fixed.get(name) or reuse.get(name) or secrets.token_urlsafe(24)
            if name in consoles:
                role = Role.OPERATOR
            else:
                role = Role.SUPERVISOR if name in supervisors else Role.OBSERVER
            tokens[tok] = Principal(name, role)
        return cls(tokens)

    def by_name(self) -> dict[str, str]:
        """Party name -> token."""
        return {p.name: t for t, p in self.tokens.items()}

    def hashes(self) -> dict[str, str]:
        """Party name -> token hash."""
        return {p.name: token_hash(t) for t, p in self.tokens.items()}

    def write(self, path: Path) -> None:
        """Write the tokens for the launcher (owner-only permissions)."""
        data = {
            name: {"token": tok, "role": self.tokens[tok].role.value}
            for name, tok in self.by_name().items()
        }
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=2)

    @staticmethod
    def read(path: Path) -> dict[str, str]:
        """Party name -> token from a token file (empty if missing or unreadable)."""
        try:
            data = json.loads(path.read_text())
            return {str(k): str(v["token"]) for k, v in data.items()}
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return {}

    def check(self, token: str | None) -> Principal:
        """The principal of ``token``; 401 if missing or unknown."""
        if not token:
            raise AuthError(401, "missing_token", "no token: send 'Authorization: Bearer <token>'")
        h = token_hash(token)
        for known, p in self._by_hash.items():
            if hmac.compare_digest(known, h):
                return p
        raise AuthError(401, "unknown_token", "unknown token")

    def issue_ticket(self, p: Principal, now: float, ttl_s: float) -> str:
        """A single-use WebSocket ticket for ``p``, valid ``ttl_s`` [s] from ``now``."""
        self._tickets = {k: v for k, v in self._tickets.items() if v[1] > now}
        ticket = secrets.token_urlsafe(24)
        self._tickets[ticket] = (p, now + ttl_s)
        return ticket

    def redeem(self, ticket: str, now: float) -> Principal:
        """The principal of a ticket (used up); 401 if unknown, used or expired."""
        entry = self._tickets.pop(ticket, None)
        if entry is None:
            raise AuthError(401, "unknown_ticket", "unknown or already used ticket")
        p, until = entry
        if now > until:
            raise AuthError(401, "expired_ticket", f"ticket expired {now - until:.1f} s ago")
        return p


class RateLimiter:
    """Token bucket: ``rate_per_s`` sustained, ``burst`` at once.

    Time is passed in (``now`` [s]); nothing here reads a clock.
    """

    def __init__(self, rate_per_s: float, burst: float) -> None:
        self.rate_per_s = rate_per_s
        self.burst = float(burst)
        self._level = float(burst)
        self._t: float | None = None
        self.refused = 0

    def _refill(self, now: float) -> None:
        if self._t is not None and now > self._t:
            self._level = min(self.burst, self._level + (now - self._t) * self.rate_per_s)
        self._t = now if self._t is None else max(self._t, now)

    def allow(self, now: float, cost: float = 1.0) -> bool:
        """Take ``cost`` units if available (a cost above the burst is never allowed)."""
        self._refill(now)
        if self._level >= cost:
            self._level -= cost
            return True
        self.refused += 1
        return False

    def empty(self, now: float) -> bool:
        """Whether not even one unit is left (nothing is taken)."""
        self._refill(now)
        return self._level < 1.0

    def charge(self, now: float, cost: float) -> None:
        """Take ``cost`` units whatever is left (the level may go below zero: a debt)."""
        self._refill(now)
        self._level -= cost


class LimiterTable:
    """One :class:`RateLimiter` per key (token, client address), the oldest keys forgotten."""

    def __init__(self, rate_per_s: float, burst: float, max_keys: int = 4096) -> None:
        self.rate_per_s = rate_per_s
        self.burst = burst
        self.max_keys = max_keys
        self._by_key: OrderedDict[str, RateLimiter] = OrderedDict()

    def __getitem__(self, key: str) -> RateLimiter:
        lim = self._by_key.get(key)
        if lim is None:
            lim = self._by_key[key] = RateLimiter(self.rate_per_s, self.burst)
            while len(self._by_key) > self.max_keys:
                self._by_key.popitem(last=False)
        else:
            self._by_key.move_to_end(key)
        return lim
