"""Compile and load everything before serving, never inside a message handler.

The arm dynamics, the executor and the console's predictor and planner are numba
kernels compiled on first use (cached on disk afterwards), and the arm models are
loaded from their URDFs on first use. Done lazily, that first use is the first
message or plant step of a live session: on a fresh machine a 5 s stall on the
event loop that stamps and delivers messages, measured by every running-max delay
estimate as link delay for the whole session. :func:`warm_up` runs the scenario
for a few seconds of virtual time and throws the result away, so every one of
those code paths has run once before the server serves or a client connects.
"""

from __future__ import annotations

import time

from scenarios.config import Scenario


def warm_up(sc: Scenario, seconds: float = 3.0) -> float:
    """Run ``sc`` for ``seconds`` of virtual time, discarding it; returns the wall time [s]."""
    from scenarios.runner import VirtualRun

    t0 = time.perf_counter()
    VirtualRun(sc, duration_s=min(seconds, sc.duration_s)).run()
    return time.perf_counter() - t0
