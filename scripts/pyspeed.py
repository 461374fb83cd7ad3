"""How fast this Python runs code like the protocol's: a fixed pure-Python workload, timed.

The virtual runtime spends about 90 % of a mission in the protocol's Python (dict and
attribute look-ups, small objects, float arithmetic, method calls, a heap), so two
builds of the same CPython version can differ by a fifth in mission time: a build
without profile-guided optimisation and with a shared libpython runs it slower than a
distribution's optimised one.

* ``scripts/bootstrap.sh`` runs this with each Python >= 3.11 it finds and builds the
  project's venv with the fastest (``PYTHON=...`` chooses one instead).
* ``benchmarks/bench_runtime.py`` prints it beside the plant-only baseline, so that a
  run's figures can be read against the host's speed at the time.

Standard library only (it runs before any venv exists).

Run: ``python3 scripts/pyspeed.py`` prints the best of three timings [s].
"""

from __future__ import annotations

import heapq
import math
import time


class _Item:
    __slots__ = ("due", "src", "value")

    def __init__(self, due: float, src: str, value: float) -> None:
        self.due = due
        self.src = src
        self.value = value

    def later(self, by: float) -> _Item:
        return _Item(self.due + by, self.src, self.value * 0.5 + by)


def workload(n: int = 60_000) -> float:
    """A fixed mix of the operations an event of the runtime does; returns a checksum."""
    heap: list[tuple[float, int, _Item]] = []
    last: dict[str, float] = {}
    names = ("c1", "c2", "c3", "g1", "S")
    total = 0.0
    for i in range(n):
        src = names[i % 5]
        it = _Item(i * 0.001, src, float(i % 97))
        heapq.heappush(heap, (it.due + (i % 7) * 0.01, i, it))
        if len(heap) > 64:
            _, _, top = heapq.heappop(heap)
            nxt = top.later(0.05)
            prev = last.get(nxt.src)
            if prev is None or nxt.value > prev:
                last[nxt.src] = nxt.value
            total += math.floor(nxt.due * 20.0) + max(nxt.value, 1.0)
        row = [it.value, it.due, total]
        total += sum(v for v in row if v > 0.0) * 1e-9
    return total


def probe(repeats: int = 3) -> float:
    """The shortest of ``repeats`` timings of :func:`workload` [s]."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        workload()
        best = min(best, time.perf_counter() - t0)
    return best


if __name__ == "__main__":
    print(f"{probe():.4f}")
