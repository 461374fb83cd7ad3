"""How fast one link's delay drifts, from samples whose send times are known.

A delay sample is learned some time after its message was sent (a probe's forward
leg, one round trip later): a sender relying on the freshest sample it knew is short
by the change of the delay since. :class:`DriftHistory` keeps, for one directed
pair, those changes over the last :data:`DRIFT_WINDOW_S` seconds (their root mean
square is :meth:`DriftHistory.drift`), the freshest sample, and the largest delay
sent within :data:`RECENT_S` of the freshest (:meth:`DriftHistory.recent_max`).

For each sample the change is its delay minus that of the freshest sample known
when it was sent. A drifting link (a random walk) changes by its drift over that
age; a link whose delays are drawn independently, by about its spread.
docs/method.md, "Delays", says what the console does with them.
"""

from __future__ import annotations

import bisect
import math
from collections import deque

__all__ = ["DRIFT_WINDOW_S", "RECENT_S", "DriftHistory"]

DRIFT_WINDOW_S = 300.0
"""How long a change of a link's delay counts towards the drift [s]."""
RECENT_S = 30.0
"""How far back from the freshest sample :meth:`DriftHistory.recent_max` looks [s]."""


class DriftHistory:
    """The samples of one directed pair with known send times, as drift statistics."""

    def __init__(self) -> None:
        # Samples in the order they were learned: when (t_known), and the freshest one
        # known by then (the largest send time so far, and its delay); squared changes
        # of the delay over one information age (t_known, change^2) with their sum.
        self._known_t: list[float] = []
        self._fresh: list[tuple[float, float]] = []  # (t_sent, delay) of the freshest
        self._changes: deque[tuple[float, float]] = deque()
        self._sum_sq = 0.0
        self._by_sent: list[tuple[float, float]] = []  # (t_sent, delay), sorted
        self._recent: float | None = None  # recent_max() until the next sample
        self._recent_known = False

    def record(self, delay_s: float, now: float, sent_at: float) -> None:
        """Add a sample of ``delay_s`` [s] learned at ``now``, sent at ``sent_at``."""
        # A sender at ``sent_at`` relied on the freshest sample it knew then; this one
        # shows what that sample was short by.
        known_t, fresh, changes = self._known_t, self._fresh, self._changes
        i = bisect.bisect_right(known_t, sent_at) - 1
        if i >= 0:
            change = delay_s - fresh[i][1]
            changes.append((now, change * change))
            self._sum_sq += change * change
        sample = (sent_at, delay_s)
        by_sent = self._by_sent
        if not by_sent or sample >= by_sent[-1]:
            by_sent.append(sample)  # the common case: sent after every sample known
        else:
            bisect.insort(by_sent, sample)
        self._recent_known = False
        if len(by_sent) > 256:
            del by_sent[: bisect.bisect_left(by_sent, (by_sent[-1][0] - RECENT_S, -math.inf))]
        known_t.append(now)
        fresh.append(sample if not fresh or sent_at >= fresh[-1][0] else fresh[-1])
        horizon = now - DRIFT_WINDOW_S
        if changes and changes[0][0] < horizon:
            self._evict(now)
        if len(known_t) > 1024:
            cut = bisect.bisect_left(known_t, now - 2 * DRIFT_WINDOW_S)
            if cut:
                del known_t[:cut]
                del fresh[:cut]

    def _evict(self, now: float) -> None:
        horizon = now - DRIFT_WINDOW_S
        while self._changes and self._changes[0][0] < horizon:
            self._sum_sq -= self._changes.popleft()[1]

    def drift(self, now: float | None) -> float:
        """Root mean square of the changes within the window ending at ``now`` [s]
        (``None``: the window as of the last sample); 0 before any change."""
        if now is not None:
            self._evict(now)
        n = len(self._changes)
        return math.sqrt(max(0.0, self._sum_sq) / n) if n else 0.0

    def changes(self) -> int:
        """How many changes :meth:`drift` rests on."""
        return len(self._changes)

    def freshest(self) -> float | None:
        """The delay of the most recently sent sample [s]; ``None`` before one."""
        return self._fresh[-1][1] if self._fresh else None

    def recent_max(self) -> float | None:
        """The largest delay sent within :data:`RECENT_S` of the freshest [s]."""
        if self._recent_known:
            return self._recent
        by_sent = self._by_sent
        if not by_sent:
            return None
        start = bisect.bisect_left(by_sent, (by_sent[-1][0] - RECENT_S, -math.inf))
        self._recent = max(d for _, d in by_sent[start:])
        self._recent_known = True
        return self._recent
