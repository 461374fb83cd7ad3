"""What a console sent: the tick of every setpoint it planned, and when chunks went out.

A refusal names a sequence and an index (or the whole sequence): the log turns it
back into the ticks the console's prediction must forget. A LATE answer names the
setpoint the arm got too late: the log says when it was sent, so the answer is a
sample of the uplink delay. Both are bounded to the latest
:data:`~mmteleop.console.agent.settings.SENT_MEMORY` sequences.
"""

from __future__ import annotations

from mmteleop.console.agent.settings import SENT_MEMORY


class SentLog:
    """Ticks and send times of a console's setpoints, by ``(seq_id, index)``."""

    def __init__(self, memory: int = SENT_MEMORY) -> None:
        self._memory = memory
        self._ticks: dict[str, dict[int, int]] = {}  # seq_id -> index -> tick, latest last
        self._sent_at: dict[str, list[tuple[int, float]]] = {}  # seq_id -> [(first, t)]

    def planned(self, seq_id: str, first_index: int, ticks: list[int]) -> None:
        """Setpoints ``first_index, first_index + 1, ...`` of ``seq_id`` run at ``ticks``."""
        seq = self._ticks.pop(seq_id, None)
        if seq is None:
            seq = {}
            if len(self._ticks) >= self._memory:
                del self._ticks[next(iter(self._ticks))]
        for i, k in enumerate(ticks, start=first_index):
            seq[i] = k
        self._ticks[seq_id] = seq

    def sent(self, seq_id: str, first_index: int, now: float) -> None:
        """A chunk of ``seq_id`` from ``first_index`` on went to an arm at ``now``."""
        chunks = self._sent_at.get(seq_id)
        if chunks is None:
            if len(self._sent_at) >= self._memory:
                del self._sent_at[next(iter(self._sent_at))]
            chunks = self._sent_at[seq_id] = []
        chunks.append((first_index, now))

    def sent_time(self, seq_id: str | None, index: int | None) -> float | None:
        """When setpoint ``(seq_id, index)`` went out (``index=None``: the sequence's
        first chunk; ``None``: not known)."""
        chunks = self._sent_at.get(seq_id) if seq_id is not None else None
        if not chunks:
            return None
        if index is None:
            return chunks[0][1]
        best = None
        for first, t in chunks:
            if first <= index:
                best = t
        return best

    def ticks_of(self, seq_id: str, index: int | None) -> list[int]:
        """The ticks of a refused setpoint (``index``) or whole sequence (``None``)."""
        seq = self._ticks.get(seq_id)
        if seq is None:
            return []
        if index is not None:
            k = seq.get(index)
            return [] if k is None else [k]
        return list(seq.values())
