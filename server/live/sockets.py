"""The consoles' and observers' sockets as the live engine sees them.

A socket registers a *sink* (writes one text frame, never blocks) when it opens
and removes it when it closes. :class:`Sockets` hands each delivery due for a
console to its sink, or counts and logs it as dropped when the console is not
connected; it broadcasts notices (e-stop, reset, failure) to every console and
observer, and remembers when each console connected, so the engine can discard
the echoes of probes sent while a fresh console was still busy starting up.

Nothing here reads a clock: every call takes the session time.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

from mmteleop import wire
from mmteleop.messages import BaseMessage, DelayEcho, StateSample
from mmteleop.server.live.sessionlog import SessionLog

Sink = Callable[[str], None]
"""Writes one text frame to a socket (non-blocking)."""


class Sockets:
    """Connected consoles (one sink each), observers' sinks, and frames out.

    Args:
        log: the session log (``connect``, ``disconnect``, ``out`` and ``drop`` rows).
        counts: the engine's counters (``out``, ``dropped`` are incremented here).
        warmup_s: echoes of probes sent this soon after a console connected are
            warm-up (:meth:`warming`) [s].
    """

    def __init__(self, log: SessionLog, counts: dict[str, int], warmup_s: float) -> None:
        self.log = log
        self.counts = counts
        self.warmup_s = warmup_s
        self.sinks: dict[str, Sink] = {}
        self.viewers: dict[int, Sink] = {}
        self.connected_at: dict[str, float] = {}
        self.delivering: float | None = None  # t_due of the frame being handed to a sink

    def attach(self, console: str, sink: Sink, now: float) -> bool:
        """Register ``console``'s socket; returns True if it replaced an older one."""
        replaced = console in self.sinks
        self.sinks[console] = sink
        self.connected_at[console] = now
        self.log.append(now, "event", src=console, kind="connect", body={"replaced": replaced})
        return replaced

    def detach(self, console: str, sink: Sink, now: float) -> bool:
        """Forget ``console``'s socket if it is still this one; returns whether it was."""
        if self.sinks.get(console) != sink:  # bound methods compare equal, never identical
            return False
        del self.sinks[console]
        self.log.append(now, "event", src=console, kind="disconnect")
        return True

    def add_viewer(self, key: int, sink: Sink | None) -> None:
        """Register (or with None, remove) an observer's socket for notices."""
        if sink is None:
            self.viewers.pop(key, None)
        else:
            self.viewers[key] = sink

    def warming(self, echo: DelayEcho) -> bool:
        """Whether ``echo`` answers a probe sent in its console's first ``warmup_s``."""
        t_conn = self.connected_at.get(echo.receiver)
        return t_conn is not None and echo.t_send < t_conn + self.warmup_s

    def deliver(self, src: str, dst: str, msg: BaseMessage, text: str, t_sent: float,
                t: float) -> None:  # fmt: skip
        """Hand ``msg`` (encoded as ``text``) from ``src`` to console ``dst``'s socket at ``t``.

        State samples are logged without a body (the arm's ``sample`` row has it).
        """
        body = None if isinstance(msg, StateSample) else text
        kind = wire.kind_of(msg)
        sink = self.sinks.get(dst)
        if sink is None:
            self.counts["dropped"] += 1
            self.log.append(t, "drop", src=src, dst=dst, kind=kind, body=body, t_due=t)
            return
        self.counts["out"] += 1
        self.log.append(t, "out", src=src, dst=dst, kind=kind, body=body, t_due=t)
        self.delivering = t  # the socket's writer times the frame against it
        try:
            sink(wire.deliver(src, text, t_sent, t))
        finally:
            self.delivering = None

    def broadcast(self, frame: dict[str, Any]) -> None:
        """Send ``frame`` to every console and observer."""
        text = json.dumps(frame)
        for sink in [*self.sinks.values(), *self.viewers.values()]:
            sink(text)
