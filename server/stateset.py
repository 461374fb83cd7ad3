"""The node's state set σ_i of one object: predicted states, replaced by measured ones.

Consoles send their accelerated predictions (stamped ``t_s`` .. ``t'_E``); the object
sends measured states. Entries are keyed by the 1 ms tick of their stamp; a measured
sample replaces a predicted entry at the same stamp (docs/method.md, "The state set
and the release"). Only a window of recent history is kept.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

from mmteleop.messages import PredictedTrajectory, StateSample

TICK_S = 1e-3


@dataclass(frozen=True)
class StateEntry:
    """One stamped state of the object."""

    t: float  # [s]
    q: tuple[float, ...]  # [rad]
    measured: bool
    source: str  # console id for predictions, object id for measurements


class StateSet:
    """σ for one object (sans-IO)."""

    def __init__(self, object_id: str, keep_s: float = 60.0) -> None:
        self.object_id = object_id
        self.keep_s = keep_s
        self._ticks: list[int] = []
        self._entries: dict[int, StateEntry] = {}
        self.latest: StateSample | None = None
        self.replaced = 0  # predicted entries overwritten by measurements

    def _put(self, entry: StateEntry) -> None:
        k = round(entry.t / TICK_S)
        old = self._entries.get(k)
        if old is None:
            bisect.insort(self._ticks, k)
        elif old.measured and not entry.measured:
            return  # a measurement is never overwritten by a prediction
        elif entry.measured and not old.measured:
            self.replaced += 1
        self._entries[k] = entry

    def add_measured(self, sample: StateSample) -> None:
        if self.latest is None or sample.t_m > self.latest.t_m:
            self.latest = sample
        self._put(StateEntry(sample.t_m, tuple(sample.q), True, sample.object_id))
        self._trim(sample.t_m)

    def add_predicted(self, pred: PredictedTrajectory) -> None:
        for t, q in zip(pred.t, pred.q, strict=True):
            self._put(StateEntry(t, tuple(q), False, pred.console_id))

    def _trim(self, now: float) -> None:
        cut = bisect.bisect_left(self._ticks, round((now - self.keep_s) / TICK_S))
        if cut:
            for k in self._ticks[:cut]:
                del self._entries[k]
            del self._ticks[:cut]

    def entries(self, t0: float = float("-inf"), t1: float = float("inf")) -> list[StateEntry]:
        """Entries with stamps in ``[t0, t1]``, in time order."""
        lo = bisect.bisect_left(self._ticks, round(t0 / TICK_S)) if t0 > float("-inf") else 0
        hi = bisect.bisect_right(self._ticks, round(t1 / TICK_S)) if t1 < float("inf") else None
        return [self._entries[k] for k in self._ticks[lo:hi]]

    def __len__(self) -> int:
        return len(self._ticks)
