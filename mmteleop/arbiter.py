"""Operation requests of one group: queue, grants, leases and the ζ bits (Eqs. 17-19).

Theory of operation
-------------------
Each group ``i`` of the current sub-task has one :class:`GroupArbiter`. It keeps the
request set ``δ_i`` (requests in order of arrival), the holders of the permission
with their lease ends, and the group's share of the operating-state vector ``ζ``:
one ``o`` bit per console and one ``v`` bit per object, set and cleared together.

The arbiter is a two-state machine (:class:`GroupState`), its transitions written as
the table :data:`TRANSITIONS`. An event the table does not allow (releasing a free
group, say) raises :class:`~mmteleop.errors.ProtocolError` and changes nothing.

* SM/SS and SM/MS groups are exclusive: the earliest request is granted when the
  objects are free; a request while they are held waits in the queue.
* MM/SS groups are shared (docs/method.md, "Requests and permission"): the
  primary's request takes the group; an auxiliary's request (forwarded by the
  primary) joins the operation while the primary holds it and waits in the queue
  while it does not.
* A lease lasts ``lease_s`` from the holder's last message; a silent holder loses the
  permission (the arm holds its last setpoint). Closing the group (sub-task switch)
  releases every holder and drops the queue.

The arbiter returns :class:`Decision` values; the node turns them into messages.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from enum import StrEnum

from mmteleop.errors import ProtocolError
from mmteleop.messages import Group, GroupKind, OperationRequest, ReleaseReason


class GroupState(StrEnum):
    """State of a group's permission."""

    FREE = "free"  #: nobody operates the group's objects
    OPERATING = "operating"  #: one console (or, MM/SS, the primary and joiners) operates


class ArbiterEvent(StrEnum):
    """Events an arbiter accepts."""

    REQUEST = "request"  #: an operation request arrived
    RELEASE = "release"  #: a holder gives the permission back
    EXPIRE = "expire"  #: the clock passed a holder's lease end
    CLOSE = "close"  #: the sub-task ended


# (state, event) -> handler method name. Anything else is illegal.
TRANSITIONS: dict[tuple[GroupState, ArbiterEvent], str] = {
    (GroupState.FREE, ArbiterEvent.REQUEST): "_on_request",
    (GroupState.OPERATING, ArbiterEvent.REQUEST): "_on_request",
    (GroupState.OPERATING, ArbiterEvent.RELEASE): "_on_release",
    (GroupState.OPERATING, ArbiterEvent.EXPIRE): "_on_expire",
    (GroupState.FREE, ArbiterEvent.CLOSE): "_on_close",
    (GroupState.OPERATING, ArbiterEvent.CLOSE): "_on_close",
}


class DecisionKind(StrEnum):
    """What the arbiter decided about one console."""

    GRANT = "grant"
    QUEUED = "queued"
    RELEASED = "released"
    DROPPED = "dropped"  #: a queued request discarded at close


@dataclass(frozen=True)
class Decision:
    """One outcome to tell a console about."""

    kind: DecisionKind
    console: str
    position: int = 0  # QUEUED: 1-based place in δ_i
    reason: ReleaseReason | None = None  # RELEASED


class GroupArbiter:
    """Permission bookkeeping of one group (sans-IO: time is passed in)."""

    def __init__(self, group: Group, lease_s: float) -> None:
        if not lease_s > 0:
            raise ProtocolError(f"lease_s must be > 0, got {lease_s!r}")
        self.group = group
        self.lease_s = float(lease_s)
        self.shared = group.group_kind is GroupKind.MM_SS
        self.state = GroupState.FREE
        self.queue: deque[OperationRequest] = deque()
        self.holders: dict[str, float] = {}  # console -> lease end [s]
        self.closed = False

    # -- ζ --------------------------------------------------------------------
    @property
    def o_bits(self) -> dict[str, int]:
        return {c: int(c in self.holders) for c in self.group.consoles}

    @property
    def v_bits(self) -> dict[str, int]:
        on = int(self.state is GroupState.OPERATING)
        return {g: on for g in self.group.objects}

    def permitted(self) -> list[str]:
        """Consoles that may command the group's objects now."""
        return sorted(self.holders)

    def next_expiry(self) -> float | None:
        return min(self.holders.values()) if self.holders else None

    def touch(self, console: str, now: float) -> None:
        """A message from a holder renews its lease."""
        if console in self.holders:
            self.holders[console] = max(self.holders[console], now + self.lease_s)

    # -- events -----------------------------------------------------------------
    def handle(
        self,
        event: ArbiterEvent,
        now: float,
        request: OperationRequest | None = None,
        console: str | None = None,
    ) -> list[Decision]:
        """Apply one event; raises ProtocolError (state unchanged) if it is illegal."""
        if self.closed:
            raise ProtocolError(f"group {self.group.group_id} is closed; refused event {event}")
        name = TRANSITIONS.get((self.state, event))
        if name is None:
            allowed = sorted(e.value for (s, e) in TRANSITIONS if s is self.state)
            raise ProtocolError(
                f"group {self.group.group_id} in state {self.state.value!r} refuses event "
                f"{event.value!r}; allowed: {allowed}"
            )
        result: list[Decision] = getattr(self, name)(now, request, console)
        return result

    def _on_request(
        self, now: float, request: OperationRequest | None, _c: str | None
    ) -> list[Decision]:
        if request is None:
            raise ProtocolError("a request event needs the request")
        who = request.console_id
        if who not in self.group.consoles:
            raise ProtocolError(f"{who} is not in group {self.group.group_id}")
        if who in self.holders:  # renewal: grant again
            self.holders[who] = now + self.lease_s
            return [Decision(DecisionKind.GRANT, who)]
        if any(r.console_id == who for r in self.queue):
            return [Decision(DecisionKind.QUEUED, who, self._position(who))]
        self.queue.append(request)
        return self._serve(now)

    def _position(self, console: str) -> int:
        return 1 + [r.console_id for r in self.queue].index(console)

    def _serve(self, now: float) -> list[Decision]:
        """Grant what can be granted from the head of δ_i; report the others' places."""
        out: list[Decision] = []
        primary = self.group.primary
        progress = True
        while progress and self.queue:
            progress = False
            head = self.queue[0].console_id
            free_for_head = self.state is GroupState.FREE and (not self.shared or head == primary)
            joins_primary = (
                self.shared and self.state is GroupState.OPERATING and primary in self.holders
            )
            if free_for_head or joins_primary:
                self._grant(head, now, out)
                progress = True
            elif self.shared and self.state is GroupState.FREE:
                # Auxiliaries wait for the primary; let the primary's request overtake.
                idx = next((i for i, r in enumerate(self.queue) if r.console_id == primary), None)
                if idx is not None:
                    req = self.queue[idx]
                    del self.queue[idx]
                    self.queue.appendleft(req)
                    progress = True
        out.extend(
            Decision(DecisionKind.QUEUED, r.console_id, i + 1) for i, r in enumerate(self.queue)
        )
        return out

    def _grant(self, console: str, now: float, out: list[Decision]) -> None:
        self.queue.popleft()
        self.holders[console] = now + self.lease_s
        self.state = GroupState.OPERATING
        out.append(Decision(DecisionKind.GRANT, console))

    def _end(self, consoles: list[str], reason: ReleaseReason, now: float) -> list[Decision]:
        out = []
        ending = list(consoles)
        if self.shared and self.group.primary in ending:
            ending = sorted(self.holders)  # the primary leaving ends the shared operation
        for c in ending:
            if c in self.holders:
                del self.holders[c]
                out.append(Decision(DecisionKind.RELEASED, c, reason=reason))
        if not self.holders:
            self.state = GroupState.FREE
        if not self.closed:
            out.extend(self._serve(now))
        return out

    def _on_release(
        self, now: float, _r: OperationRequest | None, console: str | None
    ) -> list[Decision]:
        if console not in self.holders:
            raise ProtocolError(
                f"{console} does not hold group {self.group.group_id}; "
                f"holders: {sorted(self.holders)}"
            )
        return self._end([console], ReleaseReason.RELEASED, now)

    def _on_expire(self, now: float, _r: OperationRequest | None, _c: str | None) -> list[Decision]:
        expired = [c for c, end in self.holders.items() if end <= now]
        if not expired:
            raise ProtocolError(f"no lease of group {self.group.group_id} has expired at t={now}")
        return self._end(expired, ReleaseReason.LEASE_EXPIRED, now)

    def _on_close(self, now: float, _r: OperationRequest | None, _c: str | None) -> list[Decision]:
        self.closed = True
        out = self._end(sorted(self.holders), ReleaseReason.SUBTASK_SWITCH, now)
        out.extend(Decision(DecisionKind.DROPPED, r.console_id) for r in self.queue)
        self.queue.clear()
        self.state = GroupState.FREE
        return out
