"""The contract every protocol party keeps, and the names all parties share.

A party is a sans-IO object: the mediation node (``mmteleop.server.node``), a remote site
(``mmteleop.server.remote``) or a console agent (``mmteleop.console.agent.agent``). Both runtimes
(virtual time, ``mmteleop.scenarios.virtual.runner``; live, ``mmteleop.server.live``) drive parties
only through
:class:`Party`: they hand it one message or a timer tick with the time ``now``, and
send what it returns. See docs/architecture.md.
"""

from __future__ import annotations

from typing import Protocol

from mmteleop.messages import BaseMessage

__all__ = ["NODE_ID", "Outgoing", "Party"]

NODE_ID = "S"
"""The mediation node's party id (the paper's active intermediate service node)."""

Outgoing = tuple[str, BaseMessage]
"""A message a party wants sent: ``(destination party id, message)``."""


class Party(Protocol):
    """A protocol party (sans-IO): it reads no clock and does no I/O."""

    @property
    def id(self) -> str:
        """The party's id."""
        ...

    def handle(self, msg: BaseMessage, src: str, now: float) -> list[Outgoing]:
        """One message from ``src`` at ``now`` [s]; returns what to send."""
        ...

    def on_timer(self, now: float) -> list[Outgoing]:
        """The party's periodic work at ``now`` [s]; returns what to send."""
        ...

    def next_timer(self) -> float:
        """When the party next wants :meth:`on_timer` [s] (``inf``: never)."""
        ...
