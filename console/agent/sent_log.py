"""What a console sent: the tick of every setpoint it planned, and when chunks went out.

A refusal names a sequence and an index (or the whole sequence): the log turns it
back into the ticks the console's prediction must forget. A LATE answer names the
setpoint the arm got too late: the log says when it was sent, so the answer is a
sample of the uplink delay. Answers come within a few round trips, so the log
keeps the sequences planned or sent in the last
:data:`~mmteleop.console.agent.settings.SENT_KEEP_S` (:class:`mmteleop.recent.Recent`;
at most :data:`~mmteleop.console.agent.settings.SENT_MEMORY` of them, the last
:data:`~mmteleop.console.agent.settings.SENT_INDEX_MEMORY` setpoints of each): its
memory does not grow with the session (a fused chunk is a sequence of its own, two
a second; an auxiliary's sequence is planned here and never sent from here, the
primary fuses it; a person's sequence can last for hours).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mmteleop.console.agent.settings import SENT_INDEX_MEMORY, SENT_KEEP_S, SENT_MEMORY
from mmteleop.recent import Recent


@dataclass(slots=True)
class _Sequence:
    ticks: dict[int, int] = field(default_factory=dict)  # index -> tick, latest last
    chunks: list[tuple[int, float]] = field(default_factory=list)  # (first index, send time)


class SentLog:
    """Ticks and send times of a console's setpoints, by ``(seq_id, index)``."""

    def __init__(self, memory: int = SENT_MEMORY, keep_s: float = SENT_KEEP_S,
                 index_memory: int = SENT_INDEX_MEMORY) -> None:  # fmt: skip
        self._index_memory = index_memory
        # A sequence planned or sent within keep_s stays, however long it lasts; one
        # only planned (an auxiliary's, fused by the primary) is forgotten as well.
        self._seqs: Recent[str, _Sequence] = Recent(keep_s, memory)

    def planned(self, seq_id: str, first_index: int, ticks: list[int], now: float) -> None:
        """Setpoints ``first_index, first_index + 1, ...`` of ``seq_id``, planned at
        ``now``, run at ``ticks``."""
        seq = self._seqs.touch(seq_id, now, _Sequence).ticks
        for i, k in enumerate(ticks, start=first_index):
            seq[i] = k
        while len(seq) > self._index_memory:  # a long sequence: its oldest setpoints go
            del seq[next(iter(seq))]

    def sent(self, seq_id: str, first_index: int, now: float) -> None:
        """A chunk of ``seq_id`` from ``first_index`` on went to an arm at ``now``."""
        chunks = self._seqs.touch(seq_id, now, _Sequence).chunks
        chunks.append((first_index, now))
        if len(chunks) > self._index_memory:
            del chunks[0]

    def sent_time(self, seq_id: str | None, index: int | None) -> float | None:
        """When setpoint ``(seq_id, index)`` went out (``index=None``: the sequence's
        first chunk; ``None``: not known)."""
        seq = self._seqs.get(seq_id) if seq_id is not None else None
        chunks = seq.chunks if seq is not None else None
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
        seq = self._seqs.get(seq_id)
        if seq is None:
            return []
        if index is not None:
            k = seq.ticks.get(index)
            return [] if k is None else [k]
        return list(seq.ticks.values())
