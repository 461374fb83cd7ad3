"""Compile and load everything before serving, never inside a message handler.

The arm dynamics, the executor and the console's predictor and planner are numba
kernels compiled on first use (cached on disk afterwards), and the arm models are
loaded from their URDFs on first use. Done lazily, that first use is the first
message or plant step of a live session: on a fresh machine a 5 s stall on the
event loop that stamps and delivers messages, measured by every running-max delay
estimate as link delay for the whole session. :func:`warm_up` runs the scenario
long enough for commands to travel and execute (a few round trips over the
scenario's slowest link) and throws the result away, so every one of those code
paths -- planning, fusion, the arm executing setpoints, the predictor over a
schedule -- has run once before the server serves or a client connects. A
warm-up shorter than the first command's round trip leaves those for the session
(it did: with second-long delays a 3 s warm-up left a 10 s stall after connecting).
"""

from __future__ import annotations

import time

from mmteleop.parties import NODE_ID
from mmteleop.scenarios.schema.config import Scenario

MIN_S = 3.0
"""Shortest warm-up [s] of virtual time."""
ROUND_TRIPS = 3
"""Round trips over the slowest link a warm-up covers (a request, its grant, the first
commands executed and their report back)."""


def warm_up_seconds(sc: Scenario) -> float:
    """Virtual time [s] a warm-up of ``sc`` runs: :data:`ROUND_TRIPS` round trips over
    its slowest link (delay upper bound), at least :data:`MIN_S`, at most the scenario."""
    links = sc.link_table()
    parties = [NODE_ID, *sc.console_ids, *sc.object_ids]
    slowest = max(
        (links.spec(a, b).bounds_s[1] for a in parties for b in parties if a != b), default=0.0
    )
    return min(sc.duration_s, max(MIN_S, ROUND_TRIPS * 2.0 * slowest))


def warm_up(sc: Scenario, seconds: float | None = None) -> float:
    """Run ``sc`` for ``seconds`` of virtual time (default :func:`warm_up_seconds`),
    discarding it; returns the wall time [s]."""
    from mmteleop.scenarios.virtual.runner import VirtualRun

    t0 = time.perf_counter()
    duration = warm_up_seconds(sc) if seconds is None else min(seconds, sc.duration_s)
    VirtualRun(sc, duration_s=duration).run()
    return time.perf_counter() - t0
