"""The e-stop latch of a live session: every press latches on its own.

The server hosts the arms, so an e-stop is a local, undelayed safety action: the
engine stops every arm at once and tells every socket. Releasing is a deliberate
act of whoever stopped (ISO 13850), so each press is a latch of its own:

=====================  ===============================  ==============================
event                  latch before                     latch after
=====================  ===============================  ==============================
press by ``p``         any                              ``p``'s press added (a repeated
                                                        press by ``p`` changes nothing)
reset by ``p``         ``p`` has a press                ``p``'s press cleared, the
                                                        others stand
reset by ``p``         others pressed, ``p`` did not    refused (403 ``not_presser``)
reset by a supervisor  any press stands                 every press cleared
any reset              no press stands                  refused (409 ``not_estopped``)
=====================  ===============================  ==============================

The arms stay stopped while any press stands; once the last one is cleared they
keep holding, and motion restarts only with new commands under a new grant.
Duplicated frames are harmless: a second press by the same party and a second
reset (refused, nothing to clear) change nothing.

:class:`EstopLatch` is the state and these rules; the engine applies them to the
arms and the sockets. Nothing here reads a clock.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from mmteleop.errors import MMTeleopError


@dataclass(frozen=True)
class Estop:
    """One standing press of the emergency stop (who, when [s], why)."""

    by: str
    t: float
    reason: str = ""


class ResetRefused(MMTeleopError):
    """Someone who neither pressed a standing e-stop nor supervises tried to reset."""

    status = 403
    code = "not_presser"


class NothingLatched(MMTeleopError):
    """A reset with no press standing."""

    status = 409
    code = "not_estopped"


class EstopLatch:
    """The standing presses, one per presser, in the order they were pressed."""

    def __init__(self) -> None:
        self.presses: dict[str, Estop] = {}

    @property
    def latched(self) -> Estop | None:
        """The first standing press, or None when the arms may be commanded again."""
        return next(iter(self.presses.values()), None)

    @property
    def pressers(self) -> list[str]:
        """Who has a standing press, first presser first."""
        return list(self.presses)

    def press(self, by: str, now: float, reason: str = "") -> Estop:
        """Latch ``by``'s own press (kept as first pressed if it already stands)."""
        if by not in self.presses:
            self.presses[by] = Estop(by, now, reason)
        return self.presses[by]

    def reset(self, by: str, *, supervisor: bool) -> list[Estop]:
        """Clear ``by``'s own press (a supervisor's reset clears all); the presses cleared.

        Raises:
            NothingLatched: no press stands.
            ResetRefused: ``by`` has no press of its own and does not supervise (the
                latch is unchanged).
        """
        if not self.presses:
            raise NothingLatched("no e-stop is latched; nothing to reset")
        if supervisor:
            cleared = list(self.presses.values())
            self.presses = {}
            return cleared
        if by not in self.presses:
            raise ResetRefused(
                f"{by} may not reset the e-stop pressed by {self.describe()}: each press is "
                f"released only by whoever pressed it, or by a supervisor"
            )
        return [self.presses.pop(by)]

    def replay(self, events: Iterable[tuple[str, str, float, dict[str, Any]]]) -> None:
        """Rebuild the latch from a session log's ``(kind, by, t, body)`` e-stop events.

        A resumed session keeps every press that stood when the server stopped, so a
        crash never releases an e-stop. A logged reset clears what it cleared then
        (its ``cleared`` list; logs written before per-presser latches cleared all).
        """
        for kind, by, t, body in events:
            if kind == "estop":
                self.press(by, t, str(body.get("reason") or ""))
            elif kind == "reset":
                cleared = body.get("cleared")
                for name in list(self.presses) if cleared is None else cleared:
                    self.presses.pop(name, None)

    def describe(self) -> str:
        """``"c1"``, ``"c1 and c2"``, ``"c1, c2 and c3"``: who holds the e-stop."""
        names = self.pressers
        return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"

    def as_dict(self) -> dict[str, Any] | None:
        """The latch for the session document and ``/health`` (None: released)."""
        first = self.latched
        if first is None:
            return None
        return {
            "by": first.by,
            "t": first.t,
            "reason": first.reason,
            "pressers": self.pressers,
            "presses": [{"by": e.by, "t": e.t, "reason": e.reason} for e in self.presses.values()],
        }

    def notice(self) -> dict[str, Any]:
        """The frame every socket gets while any press stands."""
        e = self.latched
        if e is None:
            raise MMTeleopError("no e-stop is latched: there is no notice to send")
        return {
            "type": "notice",
            "event": "estop",
            "by": e.by,
            "pressers": self.pressers,
            "t": e.t,
            "reason": e.reason,
            "detail": f"e-stop pressed by {self.describe()}: every arm holds; "
            "each presser resets their own press (a supervisor resets all)",
        }
