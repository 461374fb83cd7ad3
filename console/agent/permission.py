"""A console's permission life cycle, as a transition table.

A console without permission asks (the node, or an auxiliary's primary); it asks
again if no answer came within :data:`~mmteleop.console.agent.settings.REQUEST_RETRY_S`, and a deny
pushes the next ask :data:`~mmteleop.console.agent.settings.DENY_BACKOFF_S` further out. A grant
makes it the holder until the node releases it, the console releases, or a new
sub-task's table resets every permission (docs/method.md, "Requests and permission"):

===============  =======================================================
state            meaning
===============  =======================================================
``FREE``         no permission, no request out: it may ask now
``ASKED``        a request is out; it may ask again after the retry time
``DENIED``       the last answer was a deny; it may ask after the back-off
``HOLDING``      it holds the permission: it plans and commands
``RELAY_ASKED``  an MM/SS primary asked for its group, whose auxiliaries
                 want to move, while its own operator does not: it may ask
                 again after the retry time
``RELAYING``     such a primary holds the group's permission for its
                 auxiliaries: it fuses and relays their commands (Eq. 24
                 without the primary's term) and plans nothing of its own
===============  =======================================================

In an MM/SS group the primary's permission is the group's: auxiliaries join it
and leave with it (Eqs. 17-19). An operator at the primary's console who does not
want control (a person who has not pressed "Request control") must not stop the
group, so the primary asks for the group when an auxiliary asks (``RELAY``), and
an operator there who wants control, or gives it back, joins or leaves without a
message (``JOIN``, ``LEAVE``): the group's permission is held either way
(docs/method.md, "Requests and permission").

Answers arrive over links and may cross each other, so every answer is taken in
every state (a late grant still makes the console a holder, as it does at the
node). Only the console's own acts can be wrong: asking while holding or
releasing with nothing to release raises :class:`~mmteleop.errors.ProtocolError`.
"""

from __future__ import annotations

from enum import StrEnum

from mmteleop.console.agent.settings import DENY_BACKOFF_S, REQUEST_RETRY_S
from mmteleop.errors import ProtocolError


class PermState(StrEnum):
    FREE = "free"
    ASKED = "asked"
    DENIED = "denied"
    HOLDING = "holding"
    RELAY_ASKED = "relay_asked"
    RELAYING = "relaying"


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
    RELAY = "relay"
    """An MM/SS primary whose operator does not want control asks for its group,
    on behalf of an auxiliary that asked."""
    JOIN = "join"
    """The operator of a relaying primary wants control: the group's permission is
    held already, it starts to plan."""
    LEAVE = "leave"
    """The operator of an MM/SS primary gives control back while its auxiliaries
    want the group: the primary keeps (or keeps asking for) the group's permission."""


F, A, D, H = PermState.FREE, PermState.ASKED, PermState.DENIED, PermState.HOLDING
RA, R = PermState.RELAY_ASKED, PermState.RELAYING
E = PermEvent

TRANSITIONS: dict[tuple[PermState, PermEvent], PermState] = {
    (F, E.ASK): A,
    (A, E.ASK): A,
    (D, E.ASK): A,
    (RA, E.ASK): A,  # the operator now wants control: the request is theirs
    **{(s, E.GRANT): H for s in (F, A, D, H)},
    (RA, E.GRANT): R,
    (R, E.GRANT): R,  # a renewal
    **{(s, E.QUEUED): s for s in PermState},  # still waiting (the retry time runs on)
    (F, E.DENY): D,
    (A, E.DENY): D,
    (D, E.DENY): D,
    (RA, E.DENY): D,
    (H, E.DENY): H,  # a deny that crossed the grant: the grant stands
    (R, E.DENY): R,
    **{(s, E.RELEASED): F for s in PermState},
    (A, E.RELEASE): F,
    (D, E.RELEASE): F,
    (H, E.RELEASE): F,
    (RA, E.RELEASE): F,
    (R, E.RELEASE): F,
    (F, E.RETRY): F,
    (A, E.RETRY): F,
    (D, E.RETRY): F,
    (RA, E.RETRY): F,
    (H, E.RETRY): H,
    (R, E.RETRY): R,
    **{(s, E.TABLE): F for s in PermState},
    (F, E.RELAY): RA,
    (D, E.RELAY): RA,
    (RA, E.RELAY): RA,
    (R, E.JOIN): H,
    (H, E.LEAVE): R,
    (A, E.LEAVE): RA,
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
        if event in (PermEvent.ASK, PermEvent.RELAY):
            self._since = now
        elif event is PermEvent.DENY and new is PermState.DENIED:
            self._since = now + DENY_BACKOFF_S
        self.state = new
        return new

    @property
    def holding(self) -> bool:
        return self.state is PermState.HOLDING

    @property
    def relaying(self) -> bool:
        """Whether it holds its group's permission for its auxiliaries only."""
        return self.state is PermState.RELAYING

    @property
    def holds_group(self) -> bool:
        """Whether it holds the permission, for its operator or for its group."""
        return self.state in (PermState.HOLDING, PermState.RELAYING)

    @property
    def pending(self) -> bool:
        """Whether a request is out or backing off (something to withdraw)."""
        return self.state in (PermState.ASKED, PermState.DENIED)

    def may_ask(self, now: float) -> bool:
        """Whether the console may send a request at ``now``."""
        if self.state is PermState.FREE:
            return True
        if self.state in (PermState.HOLDING, PermState.RELAYING):
            return False
        return now - self._since >= REQUEST_RETRY_S
