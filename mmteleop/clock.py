"""Clocks for the runtimes: one abstraction, a wall clock and (reused) the virtual clock.

Theory of operation
-------------------
Protocol objects never read a clock; the runtime passes ``now`` to them. A runtime
gets its ``now`` from a :class:`Clock`:

- :class:`WallClock` is the live runtime's clock: seconds of the common time base
  ``t_0`` (docs/method.md, "Time base") = seconds since the server started (plus a
  start offset when a session resumes), read from ``time.monotonic`` so it never jumps
  when the system clock is set. ``unix_at(t)`` maps a session time to Unix time
  for humans and logs.
- :class:`mmteleop.vtime.VirtualClock` (reused as is) moves only when told to; tests
  drive the live server with it, deterministically.

Both expose ``now`` [s]; only the wall clock moves by itself (``realtime``).
"""

from __future__ import annotations

import math
import time
from typing import Protocol, runtime_checkable

from mmteleop.errors import ConfigError

__all__ = ["Clock", "WallClock", "is_realtime"]


@runtime_checkable
class Clock(Protocol):
    """Anything with a ``now`` [s] in the common time base."""

    @property
    def now(self) -> float: ...


class WallClock:
    """Monotonic wall clock; ``now`` = seconds since construction + ``start_s``.

    Args:
        start_s: session time at construction [s] (a resumed session continues).
    """

    realtime = True

    def __init__(self, start_s: float = 0.0) -> None:
        if not math.isfinite(start_s) or start_s < 0:
            raise ConfigError(f"start_s must be a finite time >= 0 s, got {start_s!r}")
        self.start_s = float(start_s)
        self._mono0 = time.monotonic()
        self._unix0 = time.time()

    @property
    def now(self) -> float:
        """Session time [s]."""
        return self.start_s + (time.monotonic() - self._mono0)

    def monotonic_at(self, t: float) -> float:
        """The ``time.monotonic()`` reading at session time ``t`` [s]."""
        return self._mono0 + (t - self.start_s)

    def unix_at(self, t: float) -> float:
        """Unix time [s] of session time ``t`` [s]."""
        return self._unix0 + (t - self.start_s)

    @property
    def unix_t0(self) -> float:
        """Unix time [s] of session time 0."""
        return self._unix0 - self.start_s

    def __repr__(self) -> str:
        return f"WallClock(now={self.now:.6f})"


def is_realtime(clock: Clock) -> bool:
    """Whether ``clock`` moves by itself (a runtime must then wait for it)."""
    return bool(getattr(clock, "realtime", False))
