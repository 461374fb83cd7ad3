"""The e-stop latch of a live session: who pressed it, and who may reset it.

The server hosts the arms, so an e-stop is a local, undelayed safety action: the
engine latches it on every arm at once and tells every socket. Resetting is a
deliberate act (ISO 13850): only a console that pressed the latched e-stop, or a
supervisor, may clear it, and the arms stay holding afterwards; motion restarts only
with new commands under a new grant.

:class:`EstopLatch` is the state and the reset rule; the engine applies it to the
arms and the sockets. Nothing here reads a clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from mmteleop.errors import MMTeleopError


@dataclass(frozen=True)
class Estop:
    """A latched emergency stop (who pressed it first, when, why)."""

    by: str
    t: float
    reason: str = ""


class ResetRefused(MMTeleopError):
    """Someone who neither pressed the latched e-stop nor supervises tried to reset it."""

    status = 403
    code = "not_presser"


class EstopLatch:
    """The latched e-stop (if any) and everyone who pressed it while latched."""

    def __init__(self) -> None:
        self.latched: Estop | None = None
        self.pressers: set[str] = set()

    def press(self, by: str, now: float, reason: str = "") -> Estop:
        """Latch (or, if latched, add ``by`` to the pressers); returns the latched e-stop."""
        if self.latched is None:
            self.latched = Estop(by, now, reason)
            self.pressers = set()
        self.pressers.add(by)
        return self.latched

    def check_reset(self, by: str, *, supervisor: bool) -> Estop:
        """The latched e-stop, if ``by`` may reset it; raises with the reason otherwise."""
        if self.latched is None:
            raise MMTeleopError("no e-stop is latched; nothing to reset")
        if not supervisor and by not in self.pressers:
            raise ResetRefused(
                f"{by} may not reset the e-stop pressed by {', '.join(sorted(self.pressers))}: "
                "only who pressed it, or a supervisor, resets it"
            )
        return self.latched

    def clear(self) -> None:
        self.latched = None
        self.pressers = set()

    def notice(self) -> dict[str, Any]:
        """The frame every socket gets while the e-stop is latched."""
        e = self.latched
        assert e is not None
        return {
            "type": "notice",
            "event": "estop",
            "by": e.by,
            "t": e.t,
            "reason": e.reason,
            "detail": f"e-stop latched by {e.by}: every arm holds; reset to restart",
        }
