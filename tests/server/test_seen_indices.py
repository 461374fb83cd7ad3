"""The arm's record of setpoints received stays small over a long session (issue 25)."""

from __future__ import annotations

import random
import tracemalloc

from mmteleop.robot_model.executor import SeenIndices


def test_seen_indices_answer_as_a_set_does() -> None:
    """Random sequences, chunks, repeats and gaps: the same answers as a set of pairs."""
    rng = random.Random(7)
    seen, ref = SeenIndices(), set()
    for _ in range(20_000):
        key = (f"s{rng.randrange(6)}", rng.randrange(300))
        assert (key in seen) == (key in ref), key
        if rng.random() < 0.6:
            seen.add(key)
            ref.add(key)
    assert all(k in seen for k in ref)


def test_an_hour_of_sequences_costs_kilobytes() -> None:
    """3 600 sequences of 200 setpoints in chunks of 50, each chunk sent twice (copies):
    a set of every pair held all 720 000 (tens of MB); runs hold a few per sequence."""
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        seen = SeenIndices()
        dup = 0
        for s in range(3600):
            for first in range(0, 200, 50):
                for _copy in range(2):
                    for idx in range(first, first + 50):
                        if (f"seq-{s}", idx) in seen:
                            dup += 1
                        else:
                            seen.add((f"seq-{s}", idx))
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert dup == 3600 * 200
    assert grown < 3600 * 400, grown  # under 400 B a sequence
