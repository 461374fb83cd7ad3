"""A scenario whose sub-tasks repeat: the demo that runs until Ctrl-C (``up --loop``).

:func:`looped` repeats the scenario's sub-task windows (with their needs, primaries
and sequence starts) back to back, one cycle of ``duration_s`` after the other, up
to ``horizon_s``; link outages stay in the first cycle. :func:`write_looped` writes
it as a TOML file, which ``mmteleop server`` then loads like any scenario, so the
server, the consoles (they fetch the scenario from the server) and the session log
all see the same, longer session.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import tomli_w

from scenarios.config import Scenario, parse_scenario

__all__ = ["LOOP_HORIZON_S", "looped", "write_looped"]

LOOP_HORIZON_S = 24 * 3600.0  # [s] a looped demo lasts a day of session time (432 windows)


def looped(sc: Scenario, horizon_s: float = LOOP_HORIZON_S) -> Scenario:
    """``sc`` with its sub-tasks repeated every ``sc.duration_s`` up to ``horizon_s`` [s]."""
    if not (math.isfinite(horizon_s) and horizon_s >= sc.duration_s):
        raise ValueError(
            f"horizon_s must be finite and at least the scenario's duration_s "
            f"({sc.duration_s:g} s), got {horizon_s!r}"
        )
    data: dict[str, Any] = sc.model_dump(mode="json", exclude_none=True)
    period = sc.duration_s
    cycles = int(horizon_s // period)
    subs: list[dict[str, Any]] = []
    for k in range(cycles):
        for sub in data["subtasks"]:
            s = dict(sub)
            s["t_start"] = sub["t_start"] + k * period
            s["t_end"] = sub["t_end"] + k * period
            if sub.get("sequence_starts") is not None:
                s["sequence_starts"] = [t + k * period for t in sub["sequence_starts"]]
            subs.append(s)
    data["subtasks"] = subs
    data["duration_s"] = cycles * period
    data["name"] = f"{sc.name}-looped"
    data["description"] = f"{sc.description} (sub-tasks repeated every {period:g} s)"
    return parse_scenario(data, source=f"{sc.name} (looped)")


def write_looped(sc: Scenario, path: Path, horizon_s: float = LOOP_HORIZON_S) -> Path:
    """Write :func:`looped` ``sc`` to ``path`` (TOML) and return the path."""
    data = looped(sc, horizon_s).model_dump(mode="json", exclude_none=True)
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path
