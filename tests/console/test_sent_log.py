"""What a console sent (console/agent/sent_log.py): refusals back to ticks, late answers to
send times, both bounded."""

from __future__ import annotations

from mmteleop.console.agent.sent_log import SentLog
from mmteleop.console.agent.settings import SENT_INDEX_MEMORY, SENT_KEEP_S


def test_refusals_map_back_to_ticks() -> None:
    log = SentLog()
    log.planned("c1-1", 0, [100, 101, 102], 0.0)
    log.planned("c1-1", 3, [103, 104], 0.5)  # the next chunk of the same sequence
    log.planned("c1-2", 0, [200], 0.5)
    assert log.ticks_of("c1-1", 4) == [104]
    assert log.ticks_of("c1-1", None) == [100, 101, 102, 103, 104]
    assert log.ticks_of("c1-1", 9) == [] and log.ticks_of("nope", None) == []


def test_send_time_is_that_of_the_chunk_holding_the_index() -> None:
    log = SentLog()
    log.sent("s", 0, 1.0)
    log.sent("s", 20, 2.0)
    assert log.sent_time("s", 5) == 1.0
    assert log.sent_time("s", 25) == 2.0
    assert log.sent_time("s", None) == 1.0
    assert log.sent_time("other", 0) is None and log.sent_time(None, 0) is None


def test_memory_is_bounded_and_keeps_sequences_still_in_use() -> None:
    log = SentLog(memory=3)
    log.planned("long", 0, [1], 0.0)
    for i in range(10):
        log.planned(f"f{i}", 0, [10 + i], float(i))
        log.planned("long", i + 1, [2 + i], float(i))  # still planned: stays remembered
        log.sent(f"f{i}", 0, float(i))
    assert log.ticks_of("long", 0) == [1]
    assert log.ticks_of("f0", None) == [] and log.ticks_of("f9", None) == [19]
    assert log.sent_time("f0", 0) is None and log.sent_time("f9", 0) == 9.0


def test_two_hours_of_fused_chunks_and_one_long_sequence_keep_bounded_memory() -> None:
    """A primary sends a fused chunk (a sequence of its own) twice a second, and a person
    keeps one sequence going at 20 Hz: after two hours the log holds the last
    SENT_KEEP_S of chunks and the last SENT_INDEX_MEMORY setpoints of the long one, and
    still answers for what was just sent (before: 4 096 chunks, 144 000 setpoints)."""
    log = SentLog()
    t = 0.0
    for n in range(2 * 3600 * 2):  # 2 h, a chunk every 0.5 s
        t = n * 0.5
        log.planned(f"F{n}", 0, [10 * n + k for k in range(10)], t)
        log.sent(f"F{n}", 0, t)
        log.planned("person", 10 * n, [10 * n + k for k in range(10)], t)
        log.sent("person", 10 * n, t)
    assert len(log._seqs) <= SENT_KEEP_S / 0.5 + 2
    person = log._seqs.get("person")
    assert person is not None
    assert len(person.ticks) == SENT_INDEX_MEMORY and len(person.chunks) <= SENT_INDEX_MEMORY
    last = 2 * 3600 * 2 - 1
    assert log.ticks_of(f"F{last}", 3) == [10 * last + 3] and log.sent_time(f"F{last}", 0) == t
    assert log.sent_time("person", 10 * last + 5) == t
    assert log.ticks_of("F0", None) == [] and log.sent_time("F0", 0) is None  # long gone


def test_sequences_only_planned_here_are_forgotten_too() -> None:
    """An auxiliary plans its sequences here and sends them to the primary, which fuses
    them: nothing is ever sent from this log. Before, such sequences were forgotten
    only past SENT_MEMORY (4 096 of them, each up to SENT_INDEX_MEMORY setpoints): the
    consoles' process grew about 24 MB/h in the soak. Now after SENT_KEEP_S, as sent
    ones."""
    log = SentLog()
    t = 0.0
    for n in range(3600):  # an hour, a new short sequence every second
        t = float(n)
        log.planned(f"a{n}", 0, [20 * n + k for k in range(20)], t)
    assert len(log._seqs) <= SENT_KEEP_S + 1
    assert log.ticks_of("a3599", 19) == [20 * 3599 + 19]  # the recent ones still answer
    assert log.ticks_of("a0", None) == []
