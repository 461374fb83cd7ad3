"""What a console sent (console/agent/sent_log.py): refusals back to ticks, late answers to
send times, both bounded."""

from __future__ import annotations

from mmteleop.console.agent.sent_log import SentLog


def test_refusals_map_back_to_ticks() -> None:
    log = SentLog()
    log.planned("c1-1", 0, [100, 101, 102])
    log.planned("c1-1", 3, [103, 104])  # the next chunk of the same sequence
    log.planned("c1-2", 0, [200])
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
    log.planned("long", 0, [1])
    for i in range(10):
        log.planned(f"f{i}", 0, [10 + i])
        log.planned("long", i + 1, [2 + i])  # still planned: stays remembered
        log.sent(f"f{i}", 0, float(i))
    assert log.ticks_of("long", 0) == [1]
    assert log.ticks_of("f0", None) == [] and log.ticks_of("f9", None) == [19]
    assert log.sent_time("f0", 0) is None and log.sent_time("f9", 0) == 9.0
