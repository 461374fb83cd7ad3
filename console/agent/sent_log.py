"""What a console sent: the tick of every setpoint it planned, and when chunks went out.

A refusal names a sequence and an index (or the whole sequence): the log turns it
back into the ticks the console's prediction must forget. A LATE answer names the
setpoint the arm got too late: the log says when it was sent, so the answer is a
sample of the uplink delay. Answers come within a few round trips, so the log
keeps what was sent in the last :data:`~mmteleop.console.agent.settings.SENT_KEEP_S`
(and at most :data:`~mmteleop.console.agent.settings.SENT_MEMORY` sequences, the
last :data:`~mmteleop.console.agent.settings.SENT_INDEX_MEMORY` setpoints of each):
its memory no longer grows with the session (a fused chunk is a sequence of its
own, two a second, and a person's sequence can last for hours).
"""

from __future__ import annotations

from collections import OrderedDict

from mmteleop.console.agent.settings import SENT_INDEX_MEMORY, SENT_KEEP_S, SENT_MEMORY


class SentLog:
    """Ticks and send times of a console's setpoints, by ``(seq_id, index)``."""

    def __init__(self, memory: int = SENT_MEMORY, keep_s: float = SENT_KEEP_S,
                 index_memory: int = SENT_INDEX_MEMORY) -> None:  # fmt: skip
        self._memory = memory
        self._keep_s = keep_s
        self._index_memory = index_memory
        self._ticks: dict[str, dict[int, int]] = {}  # seq_id -> index -> tick, latest last
        self._sent_at: dict[str, list[tuple[int, float]]] = {}  # seq_id -> [(first, t)]
        self._last_sent: OrderedDict[str, float] = OrderedDict()  # seq_id -> last send

    def planned(self, seq_id: str, first_index: int, ticks: list[int]) -> None:
        """Setpoints ``first_index, first_index + 1, ...`` of ``seq_id`` run at ``ticks``."""
        seq = self._ticks.pop(seq_id, None)
        if seq is None:
            seq = {}
            if len(self._ticks) >= self._memory:
                del self._ticks[next(iter(self._ticks))]
        for i, k in enumerate(ticks, start=first_index):
            seq[i] = k
        while len(seq) > self._index_memory:  # a long sequence: its oldest setpoints go
            del seq[next(iter(seq))]
        self._ticks[seq_id] = seq

    def sent(self, seq_id: str, first_index: int, now: float) -> None:
        """A chunk of ``seq_id`` from ``first_index`` on went to an arm at ``now``."""
        chunks = self._sent_at.get(seq_id)
        if chunks is None:
            if len(self._sent_at) >= self._memory:
                del self._sent_at[next(iter(self._sent_at))]
            chunks = self._sent_at[seq_id] = []
        chunks.append((first_index, now))
        if len(chunks) > self._index_memory:
            del chunks[0]
        self._last_sent[seq_id] = now
        self._last_sent.move_to_end(seq_id)
        while self._last_sent:  # what was last sent longer ago than keep_s is forgotten
            old, t = next(iter(self._last_sent.items()))
            if now - t <= self._keep_s:
                break
            del self._last_sent[old]
            self._ticks.pop(old, None)
            self._sent_at.pop(old, None)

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
