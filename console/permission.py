"""A console's permission life cycle, as a transition table.

A console without permission asks (the node, or an auxiliary's primary); it asks
again if no answer came within :data:`~console.settings.REQUEST_RETRY_S`, and a deny
pushes the next ask :data:`~console.settings.DENY_BACKOFF_S` further out. A grant
makes it the holder until the node releases it, the console releases, or a new
sub-task's table resets every permission (docs/method.md, "Permission"):

============  ==========================================================
state         meaning
============  ==========================================================
``FREE``      no permission, no request out: it may ask now
``ASKED``     a request is out; it may ask again after the retry time
``DENIED``    the last answer was a deny; it may ask after the back-off
``HOLDING``   it holds the permission: it plans and commands
============  ==========================================================

Answers arrive over links and may cross each other, so every answer is taken in
every state (a late grant still makes the console a holder, as it does at the
node). Only the console's own acts can be wrong: asking while holding or
releasing with nothing to release raises :class:`~mmteleop.errors.ProtocolError`.
"""

from __future__ import annotations

from enum import StrEnum

from console.settings import DENY_BACKOFF_S, REQUEST_RETRY_S
from mmteleop.errors import ProtocolError


class PermState(StrEnum):
    FREE = "free"
    ASKED = "asked"
    DENIED = "denied"
    HOLDING = "holding"


class PermEvent(StrEnum):
    ASK = "ask"
    """The console sends an operation request."""
    GRANT = "grant"
    QUEUED = "queued"
    DENY = "deny"
    RELEASED = "released"
    """The node (or the primary) took the permission back."""
    RELEASE = "release"
    """The console gives the permission back, or withdraws its request."""
    RETRY = "retry"
    """The operator asks anew: any back-off ends."""
    TABLE = "table"
    """A new group table: every permission starts afresh."""


F, A, D, H = PermState.FREE, PermState.ASKED, PermState.DENIED, PermState.HOLDING
E = PermEvent

TRANSITIONS: dict[tuple[PermState, PermEvent], PermState] = {
    (F, E.ASK): A,
    (A, E.ASK): A,
    (D, E.ASK): A,
    **{(s, E.GRANT): H for s in PermState},
    **{(s, E.QUEUED): s for s in PermState},  # still waiting (the retry time runs on)
    (F, E.DENY): D,
    (A, E.DENY): D,
    (D, E.DENY): D,
    (H, E.DENY): H,  # a deny that crossed the grant: the grant stands
    **{(s, E.RELEASED): F for s in PermState},
    (A, E.RELEASE): F,
    (D, E.RELEASE): F,
    (H, E.RELEASE): F,
    (F, E.RETRY): F,
    (A, E.RETRY): F,
    (D, E.RETRY): F,
    (H, E.RETRY): H,
    **{(s, E.TABLE): F for s in PermState},
}


class Permission:
    """One console's permission state (see the module docstring for the table)."""

    def __init__(self) -> None:
        self.state = PermState.FREE
        self._since = 0.0  # ASKED: when it asked; DENIED: the deny's time + back-off

    def handle(self, event: PermEvent, now: float) -> PermState:
        """Apply ``event`` at ``now``; returns the new state."""
        try:
            new = TRANSITIONS[(self.state, event)]
        except KeyError:
            raise ProtocolError(
                f"permission: {event.value!r} in state {self.state.value!r}"
            ) from None
        if event is PermEvent.ASK:
            self._since = now
        elif event is PermEvent.DENY and new is PermState.DENIED:
            self._since = now + DENY_BACKOFF_S
        self.state = new
        return new

    @property
    def holding(self) -> bool:
        return self.state is PermState.HOLDING

    @property
    def pending(self) -> bool:
        """Whether a request is out or backing off (something to withdraw)."""
        return self.state in (PermState.ASKED, PermState.DENIED)

    def may_ask(self, now: float) -> bool:
        """Whether the console may send a request at ``now``."""
        if self.state is PermState.FREE:
            return True
        if self.state is PermState.HOLDING:
            return False
        return now - self._since >= REQUEST_RETRY_S
