"""A scenario that runs until Ctrl-C: the demo of ``up --loop`` (scripts/up).

:func:`repeating` marks a scenario ``repeat = true``: its sub-task windows (with their
needs, primaries and sequence starts) start over every ``duration_s``, without end.
Nothing is unrolled: the node's schedule maps session time onto the one cycle
(:meth:`mmteleop.messages.SubtaskSchedule.index_at`, ``period_s``), the consoles' planners
repeat the sequence starts, the scripted tours return home and start over
(:func:`mmteleop.console.operators.behaviours.make_behaviour`, ``repeat``), and the session never
ends (:attr:`mmteleop.scenarios.schema.config.Scenario.end_s`). So the state does not grow with the
session's length; only the session log does. Link outages stay where they are (the first cycle).

:func:`write_looped` writes the repeating scenario as a TOML file, which
``mmteleop server`` then loads like any scenario, so the server, the consoles (they
fetch the scenario from the server) and the session log (which stores it: ``mmteleop
export`` and ``score`` need no ``--scenario``) all see the same session.

:func:`unrolled` is the other way round: the finite scenario of a repeating one's first
``until_s`` seconds (whole cycles), for what scores or draws a finished log.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import tomli_w

from mmteleop.scenarios.schema.config import Scenario, parse_scenario

__all__ = ["repeating", "unrolled", "write_looped"]

LOOP_SUFFIX = "-looped"
"""Appended to a repeating scenario's name (a log of it is not one of the original)."""


def repeating(sc: Scenario) -> Scenario:
    """``sc`` with ``repeat = true``: its sub-tasks start over every ``duration_s``."""
    if sc.repeat:
        return sc
    data: dict[str, Any] = sc.model_dump(mode="json", exclude_none=True)
    data["repeat"] = True
    data["name"] = f"{sc.name}{LOOP_SUFFIX}"
    data["description"] = f"{sc.description} (sub-tasks repeated every {sc.duration_s:g} s)"
    return parse_scenario(data, source=f"{sc.name} (looped)")


def unrolled(sc: Scenario, until_s: float) -> Scenario:
    """The finite scenario of ``sc``'s first cycles covering ``[0, until_s]`` [s].

    A scenario that does not repeat is returned as it is. The name stays (it is the
    same session's scenario).
    """
    if not sc.repeat:
        return sc
    if not (math.isfinite(until_s) and until_s >= 0.0):
        raise ValueError(f"until_s must be a finite time >= 0 [s], got {until_s!r}")
    data: dict[str, Any] = sc.model_dump(mode="json", exclude_none=True)
    period = sc.duration_s
    cycles = max(1, math.ceil(until_s / period))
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
    data["repeat"] = False
    return parse_scenario(data, source=f"{sc.name} (first {cycles} cycles)")


def write_looped(sc: Scenario, path: Path) -> Path:
    """Write :func:`repeating` ``sc`` to ``path`` (TOML) and return the path."""
    data = repeating(sc).model_dump(mode="json", exclude_none=True)
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path
