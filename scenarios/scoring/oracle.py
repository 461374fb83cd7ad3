"""The consistency oracle of a virtual run: what each console expected vs. what ran.

See docs/method.md, "Audit".

Theory of operation
-------------------
A console's ghost rolls its last measured state forward through the commands it
expects to run (:mod:`mmteleop.console.agent.book`). When every command that runs between that
measurement and now is one the console holds, the ghost is wrong only by the model
mismatch and the sensor noise. A run made with ``VirtualRun(..., audit=True)`` keeps
what is needed to check that, tick by tick:

* each arm's log (:class:`mmteleop.server.remote.ArmAudit`): every setpoint applied, with
  its plant tick (of several at one tick the last wins), and every one refused or
  dropped, with the reason;
* each console's book journal: from when on it held what for which tick;
* per console and recorded sample, the measurement its prediction was anchored on.

For every command tick ``k`` (``t_e = k * period``) of an object a console predicts,
its fate (:class:`Fate`) compares what the console held when the tick ran (its last
journal entry for ``k`` at or before ``t_E``) with what the arm ran:

=========  ===========================================================================
MATCH      it held the command that ran (or a stand-in equal to it)
MISMATCH   it held a known command and another one ran: a bug, never noise
STALE      it held a shared command from a console that was not the primary then
REFUSED    it held a known command the arm refused or dropped (late, too fast, ...)
LOST       it held a known command that never reached the arm
UNKNOWN    a command ran that it did not hold, or held only a stand-in for
GUESSED    it held a stand-in where nothing ran
=========  ===========================================================================

A console's own setpoint sent straight to the arm is "known" unless a shared one ran
at its tick (the arm lets shared intent win): then the console did not know.

The error budget built on these fates is :mod:`mmteleop.scenarios.scoring.budget`.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np

from mmteleop.console.agent.book import Held, JournalEntry
from mmteleop.errors import ConfigError

if TYPE_CHECKING:
    from mmteleop.scenarios.virtual.runner import VirtualRun

__all__ = ["Fate", "TickCheck", "Windows", "check_ticks"]

_Q_TOL = 1e-12  # [rad] the same command arrives bit for bit; this only absorbs -0.0


class Fate(StrEnum):
    """What became of one command tick, seen from one console (module docstring)."""

    MATCH = "match"
    MISMATCH = "mismatch"
    STALE = "stale"
    REFUSED = "refused"
    LOST = "lost"
    UNKNOWN = "unknown"
    GUESSED = "guessed"


@dataclass(frozen=True)
class _Ran:
    t: float
    q: np.ndarray
    origin: str
    shared: bool


class _ArmView:
    """What one arm ran and refused, per command tick."""

    def __init__(self, run: VirtualRun, obj: str, period: float) -> None:
        remote = run.remotes[obj]
        audit = remote.audit
        if audit is None:
            raise ConfigError("the run was made without audit=True: nothing to check")
        dt = remote.plant.dt
        self.ran: dict[int, _Ran] = {}
        for tick, sp in audit.applied:  # in order: of several at one tick the last wins
            k = round(sp.t_e / period)
            self.ran[k] = _Ran(tick * dt, np.asarray(sp.q), sp.origin, sp.priority > 0)
        self.refused: set[int] = {round(r.t_e / period) for r in audit.refused}


def _windows(run: VirtualRun) -> list[tuple[float, float, dict[str, str]]]:
    sc = run.scenario
    return [(st.t_start, st.t_end, dict(st.primaries or {})) for st in sc.subtasks]


Windows = Sequence[tuple[float, float, dict[str, str]]]


def _primary_at(windows: Windows, obj: str, t: float) -> str | None:
    for t0, t1, prim in windows:
        if t0 <= t < t1:
            return prim.get(obj)
    return None


class _Timeline:
    """One console's journal for one object: what it held per tick, over time."""

    def __init__(self, entries: Sequence[JournalEntry]) -> None:
        self.by_tick: dict[int, list[JournalEntry]] = defaultdict(list)
        for e in entries:
            self.by_tick[e.tick].append(e)
        self._times = {k: [e.t for e in es] for k, es in self.by_tick.items()}

    def held_at(self, k: int, t: float) -> JournalEntry | None:
        """The last entry for tick ``k`` made at or before ``t`` (``None``: nothing)."""
        es = self.by_tick.get(k)
        if not es:
            return None
        i = bisect.bisect_right(self._times[k], t + 1e-12)
        if i == 0:
            return None
        e = es[i - 1]
        return None if e.held is None else e


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.max(np.abs(np.asarray(a) - b)) <= _Q_TOL)


def _fates(
    timeline: _Timeline,
    arm: _ArmView,
    ticks: Sequence[int],
    period: float,
    windows: Sequence[tuple[float, float, dict[str, str]]],
    obj: str,
) -> dict[int, Fate]:
    out: dict[int, Fate] = {}
    for k in ticks:
        ran = arm.ran.get(k)
        t_run = ran.t if ran is not None else k * period
        e = timeline.held_at(k, t_run)
        known = e is not None and e.held is not None and e.held.known
        if e is not None and e.held is Held.OWN and ran is not None and ran.shared:
            known = False  # its own command lost the tick to a shared one it did not hold
        if not known:
            if ran is None:
                if e is not None:
                    out[k] = Fate.GUESSED
                continue
            same = e is not None and e.q is not None and _same(e.q, ran.q)
            out[k] = Fate.MATCH if same else Fate.UNKNOWN
            continue
        assert e is not None and e.q is not None
        stale = e.held is Held.SHARED and e.sender != _primary_at(windows, obj, k * period)
        if ran is None:
            out[k] = Fate.STALE if stale else (Fate.REFUSED if k in arm.refused else Fate.LOST)
        elif _same(e.q, ran.q):
            out[k] = Fate.MATCH
        else:
            out[k] = Fate.STALE if stale else Fate.MISMATCH
    return out


def _switch_ends(
    arm: _ArmView, windows: Sequence[tuple[float, float, dict[str, str]]], obj: str, period: float
) -> list[tuple[int, int]]:
    """Per window, the tick range from its start to the first tick its primary ran."""
    spans = []
    for t0, t1, prim in windows:
        p = prim.get(obj)
        k0, k1 = math.ceil(t0 / period - 1e-9), math.ceil(t1 / period - 1e-9)
        first = k1
        for k in range(k0, k1):
            r = arm.ran.get(k)
            if r is not None and (p is None or r.origin == p):
                first = k
                break
        spans.append((k0, first))
    return spans


@dataclass(frozen=True)
class TickCheck:
    """The oracle's verdict for one run.

    Attributes:
        fates: Console -> object -> command tick -> :class:`Fate`, for the ticks of
            the object each console predicted, while it did (ticks where it held
            nothing and nothing ran are left out).
        switch_spans: Object -> per sub-task window, the tick range from the window's
            start to the first tick its primary ran (the switch transient).
    """

    fates: Mapping[str, Mapping[str, Mapping[int, Fate]]]
    switch_spans: Mapping[str, Sequence[tuple[int, int]]]

    def counts(self, console: str) -> Counter[Fate]:
        """Ticks per fate of one console."""
        out: Counter[Fate] = Counter()
        for f in self.fates.get(console, {}).values():
            out.update(f.values())
        return out


def check_ticks(run: VirtualRun) -> TickCheck:
    """The fate of every command tick, for every console (module docstring).

    Args:
        run: A :class:`~mmteleop.scenarios.virtual.runner.VirtualRun` made with ``audit=True``, run.

    Raises:
        ConfigError: The run was not audited.
    """
    if not run.audit:
        raise ConfigError("the run was made without audit=True: nothing to check")
    period = run.scenario.method.command_period_s
    windows = _windows(run)
    arms = {g: _ArmView(run, g, period) for g in run.remotes}
    spans = {g: _switch_ends(arms[g], windows, g, period) for g in arms}
    fates: dict[str, dict[str, dict[int, Fate]]] = {}
    for cid, agent in run.consoles.items():
        per_obj: dict[str, list[JournalEntry]] = defaultdict(list)
        for e in agent.book.journal or []:
            per_obj[e.obj].append(e)
        records = run.ghost_log[cid]
        # Ticks that count for this console: those of the object it predicted, from one
        # recorded sample to the next.
        ticks_of: dict[str, list[int]] = defaultdict(list)
        for a, b in itertools.pairwise(records):
            k0, k1 = math.floor(a.t / period + 1e-9) + 1, math.floor(b.t / period + 1e-9)
            ticks_of[a.obj].extend(range(k0, k1 + 1))
        fates[cid] = {
            obj: _fates(_Timeline(per_obj.get(obj, [])), arms[obj], ticks, period, windows, obj)
            for obj, ticks in ticks_of.items()
            if obj in arms
        }
    return TickCheck(fates, spans)
