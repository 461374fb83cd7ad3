"""What the live engine keeps about its own health: lags and a failure.

* :class:`LagStats`: how late the scheduler ran its items (processing time minus due
  time). The summary reports the recent window (p50/p99/max over the last
  ``window_s`` seconds of items) beside the maximum since serving started, so a
  start-up stall never hides a steady-state peak, nor the other way round.
* :class:`Failure`: the scheduler hit an error it cannot confine to one message;
  the engine stops scheduling, every arm holds, and :class:`EngineFailed` (503)
  answers every call that would need the engine to move.

The e-stop latch is :mod:`mmteleop.server.live.estop`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mmteleop.errors import MMTeleopError


class EngineFailed(MMTeleopError):
    """The engine's scheduler failed; nothing that needs it can be served (503)."""

    status = 503
    code = "engine_failed"

    def __init__(self, failure: Failure) -> None:
        self.failure = failure
        self.detail = (
            f"the server's scheduler failed at t = {failure.t:.3f} s ({failure.error}); "
            "every arm holds; restart the server to resume the session"
        )
        super().__init__(self.detail)


@dataclass(frozen=True)
class Failure:
    """Why and when the scheduler stopped."""

    t: float
    error: str
    where: str
    traceback: str = field(repr=False, default="")

    def as_dict(self) -> dict[str, Any]:
        return {"t": self.t, "error": self.error, "where": self.where}


@dataclass
class LagStats:
    """How late the engine ran items (processing time minus due time) [s].

    Args:
        window_s: the span of the recent figures [s] (by due time).
    """

    window_s: float = 10.0
    items: int = 0
    late: int = 0  # items later than ``warn_s``
    max_s: float = 0.0  # since counting started
    last_s: float = 0.0
    recent: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=8192))
    memo_s: float = 0.25
    """The window's percentiles are recomputed once the newest item is this much later
    [s] (or a lag passes their max): ``/health`` polled in a flood stays cheap."""
    _memo: tuple[float, float, dict[str, float]] | None = field(default=None, repr=False)

    def add(self, t_due: float, lag_s: float, warn_s: float) -> None:
        if self._memo is not None and lag_s > self._memo[1]:
            self._memo = None  # a new peak shows at once
        self.items += 1
        self.last_s = lag_s
        self.recent.append((t_due, lag_s))
        if lag_s > self.max_s:
            self.max_s = lag_s
        if lag_s > warn_s:
            self.late += 1

    def reset(self) -> None:
        """Start counting afresh (when serving starts: warm-up is not a lag)."""
        self.items = self.late = 0
        self.max_s = self.last_s = 0.0
        self.recent.clear()
        self._memo = None

    def summary(self) -> dict[str, float | int]:
        """Counts; p50/p99/max of the items due in the last ``window_s``; max since start."""
        t_end = self.recent[-1][0] if self.recent else 0.0
        memo = self._memo
        if memo is None or not 0 <= t_end - memo[0] < self.memo_s:
            lags = [lag for t, lag in self.recent if t >= t_end - self.window_s] or [0.0]
            arr = np.asarray(lags)
            window = {"max_s": float(arr.max()), "p50_s": float(np.percentile(arr, 50)),
                      "p99_s": float(np.percentile(arr, 99))}  # fmt: skip
            memo = self._memo = (t_end, window["max_s"], window)
        return {
            "items": self.items,
            "late": self.late,
            "window_s": self.window_s,
            **memo[2],
            "last_s": self.last_s,
            "max_since_start_s": self.max_s,
        }
