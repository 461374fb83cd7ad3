"""What a console expects each object to execute, tick by tick: the ghost's basis.

A console shows an object as predicted now: the newest measured state, rolled
forward through the commands it expects the arm to run since that measurement
(docs/method.md, "Shared prediction"). Those commands come from two sources:

* its own plan (:attr:`Held.OWN`, :attr:`Held.GUESS`): the setpoints it plans. When
  it sends them straight to the arm (single-console group, a primary, a console that
  does not share) they are what the arm runs (``OWN``); an auxiliary's own setpoints
  go to the primary and only stand in for the fused command (``GUESS``);
* shared intent (:attr:`Held.SHARED`): the fused commands of the group's primary
  (Eq. 24), or a primary's own fused stream.

At the arm a shared setpoint wins its tick over a private one; the book keeps the
same rule: a shared command replaces an own one at its tick, and an own one never
displaces a shared one. Ticks are the command grid, ``k = round(t_e / period)``.

The book feeds each object's :class:`~mmteleop.robot_model.predictor.FastPredictor` and its
no-sharing shadow (own plan only, the baseline of the metrics), answers what the
ghost rests on (:meth:`CommandBook.basis`), and, when asked to, journals every
change with the time it was made, for the consistency oracle of the virtual
runtime (:mod:`mmteleop.scenarios.scoring.oracle`).
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Iterable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from mmteleop.checks import FloatArray
from mmteleop.messages import StateSample
from mmteleop.robot_model.plant import PlantConfig
from mmteleop.robot_model.predictor import FastPredictor
from mmteleop.robot_model.samples import measurement_of

__all__ = ["Basis", "CommandBook", "GhostBasis", "Held", "JournalEntry", "scan_held"]

BASIS_LOOKAHEAD_S = 60.0  # [s] how far past now known commands are counted


class Held(StrEnum):
    """What a console holds for one tick of an object."""

    OWN = "own"
    """Its own setpoint, sent straight to the arm: what runs unless a shared one wins."""
    GUESS = "guess"
    """Its own setpoint, standing in for a fused command it has not received."""
    SHARED = "shared"
    """A fused (shared) command of the group's primary: what the arm runs."""

    @property
    def known(self) -> bool:
        """Whether the console knows this is the command the arm gets."""
        return self is not Held.GUESS


class GhostBasis(StrEnum):
    """What the predicted-now ghost rests on."""

    KNOWN = "known"
    """Every command from the measurement to now is known."""
    OWN_PLAN = "own_plan"
    """Since ``since_s`` the ghost follows the console's own plan as a stand-in."""
    HOLD = "hold"
    """Since ``since_s`` no command is known; the arm is assumed to hold."""
    NONE = "none"
    """No measured state yet: no ghost."""


@dataclass(frozen=True)
class Basis:
    """The ghost's basis at one time (:meth:`CommandBook.basis`).

    Attributes:
        kind: What the ghost rests on.
        known_until_s: Execution time of the last of the known commands that follow
            the measurement without a gap [s] (``None``: none known).
        since_s: For ``OWN_PLAN`` and ``HOLD``: from when on the commands are not
            known [s].
    """

    kind: GhostBasis
    known_until_s: float | None = None
    since_s: float | None = None

    def describe(self, now: float) -> str:
        """One status line for an operator, e.g. ``all commands known up to +3.2 s``."""
        if self.kind is GhostBasis.NONE:
            return "no measured state yet"
        if self.kind is GhostBasis.KNOWN:
            if self.known_until_s is None or self.known_until_s <= now:
                return "all commands known (nothing more is queued)"
            return f"all commands known up to +{self.known_until_s - now:.1f} s"
        since = f"since {self.since_s:.1f} s" if self.since_s is not None else ""
        if self.kind is GhostBasis.OWN_PLAN:
            return f"own plan only {since} (shared commands not received)".replace("  ", " ")
        return f"no command known {since}: hold assumed".replace("  ", " ")


class JournalEntry(NamedTuple):
    """One change of the book (audit mode): at ``t`` the console started to hold
    ``held`` with target ``q`` for ``tick`` of ``obj`` (``held`` None: it dropped it)."""

    t: float
    obj: str
    tick: int
    held: Held | None
    q: FloatArray | None
    sender: str


class _Object:
    """The book of one object: its predictors and what is held per tick."""

    def __init__(self, config: PlantConfig, latest: StateSample | None) -> None:
        self.pred = FastPredictor(config)
        self.shadow = FastPredictor(config, check_limits=False)
        if latest is not None:
            m = measurement_of(latest)
            self.pred.update(m)
            self.shadow.update(m)
        self.held: dict[int, Held] = {}
        self.shared_by: dict[int, str] = {}  # tick -> sender of its shared command
        self.pruned_below = -math.inf


def _own(k: int) -> Hashable:
    return ("own", k)


def _fused(k: int) -> Hashable:
    return ("fused", k)


class CommandBook:
    """One console's expected commands of every object it predicts (module docstring).

    Args:
        console_id: The console (names the sender of its own entries).
        period_s: Command period [s]: tick ``k`` executes at ``k * period_s``.
        journal: Keep a journal of every change (for the audit of a virtual run).
    """

    def __init__(self, console_id: str, period_s: float, *, journal: bool = False) -> None:
        self.id = console_id
        self.period = float(period_s)
        self._objects: dict[str, _Object] = {}
        self.journal: list[JournalEntry] | None = [] if journal else None

    # -- objects -------------------------------------------------------------------
    def track(self, obj: str, config: PlantConfig, latest: StateSample | None) -> None:
        """Start predicting ``obj`` (anchored on ``latest`` if a state is known)."""
        if obj not in self._objects:
            self._objects[obj] = _Object(config, latest)

    def __contains__(self, obj: object) -> bool:
        return obj in self._objects

    def objects(self) -> list[str]:
        return list(self._objects)

    def predictor(self, obj: str) -> FastPredictor:
        """The predictor of ``obj`` (own plan and shared intent)."""
        return self._objects[obj].pred

    def shadow(self, obj: str) -> FastPredictor:
        """The no-sharing shadow predictor of ``obj`` (own plan only)."""
        return self._objects[obj].shadow

    def held(self, obj: str, tick: int) -> Held | None:
        """What is held for ``tick`` of ``obj`` (``None``: nothing)."""
        b = self._objects.get(obj)
        return None if b is None else b.held.get(tick)

    # -- inputs --------------------------------------------------------------------
    def measured(self, s: StateSample) -> None:
        """A new measured state of an object (both predictors anchor on it lazily)."""
        b = self._objects.get(s.object_id)
        if b is None:
            return
        m = measurement_of(s)
        b.pred.update(m)
        b.shadow.update(m)
        # Ticks that ran before the measurement no longer matter to the ghost.
        cut = math.floor(s.t_m / self.period) - 1
        if cut - b.pruned_below > 200:
            b.held = {k: h for k, h in b.held.items() if k >= cut}
            b.shared_by = {k: c for k, c in b.shared_by.items() if k >= cut}
            b.pruned_below = cut

    def plan(
        self, obj: str, ticks: Sequence[int], qs: FloatArray, now: float, *, sent: bool
    ) -> None:
        """The console's own setpoints ``qs`` (n, nq) for ``ticks``; ``sent``: they go
        straight to the arm (else they stand in for fused commands)."""
        b = self._objects[obj]
        t_es = np.asarray(ticks, dtype=np.float64) * self.period
        b.shadow.add_setpoint_array([_own(k) for k in ticks], t_es, qs)
        status = Held.OWN if sent else Held.GUESS
        held = b.held
        fresh = [i for i, k in enumerate(ticks) if k not in held]
        if not fresh:
            return
        if len(fresh) < len(ticks):
            idx = np.asarray(fresh)
            ticks = [ticks[i] for i in fresh]
            t_es, qs = t_es[idx], qs[idx]
        b.pred.add_setpoint_array([_own(k) for k in ticks], t_es, qs)
        for k in ticks:
            held[k] = status
        if self.journal is not None:
            self.journal.extend(
                JournalEntry(now, obj, k, status, q, self.id)
                for k, q in zip(ticks, qs, strict=True)
            )

    def share(
        self, obj: str, ticks: Sequence[int], qs: Iterable[FloatArray], now: float, sender: str
    ) -> None:
        """Shared (fused) commands of ``sender`` for ``ticks``: they replace whatever is
        held at those ticks; a tick already shared is kept (a duplicate)."""
        b = self._objects[obj]
        held, period = b.held, self.period
        shared = Held.SHARED  # (an enum member lookup costs per tick)
        rows: list[tuple[Hashable, Hashable, float, FloatArray]] = []
        taken: list[tuple[int, FloatArray]] = []
        for k, q in zip(ticks, qs, strict=True):
            if held.get(k) is shared:
                continue
            rows.append((_own(k), _fused(k), k * period, q))
            taken.append((k, q))
        if not rows:
            return
        b.pred.replace_setpoints(rows)
        shared_by = b.shared_by
        for k, _ in taken:
            held[k] = shared
            shared_by[k] = sender
        if self.journal is not None:
            self.journal.extend(JournalEntry(now, obj, k, Held.SHARED, q, sender) for k, q in taken)

    def forget(self, obj: str, ticks: Iterable[int], now: float) -> None:
        """This console's setpoints the arm refused at ``ticks``: they will not run.

        A shared command another console sent for one of those ticks stays: it is a
        different command, and the arm may well run it.
        """
        b = self._objects.get(obj)
        if b is None:
            return
        mine = [k for k in ticks if b.shared_by.get(k, self.id) == self.id]
        b.pred.remove_setpoints([key for k in mine for key in (_own(k), _fused(k))])
        b.shadow.remove_setpoints([_own(k) for k in mine])
        for k in mine:
            b.shared_by.pop(k, None)
            if b.held.pop(k, None) is not None and self.journal is not None:
                self.journal.append(JournalEntry(now, obj, k, None, None, self.id))

    def clear_from(self, t: float, now: float, *, own_only: bool = False) -> None:
        """Nothing held from execution time ``t`` on will run (a permission ended).

        With ``own_only`` only the console's own setpoints go; shared commands stay
        (an auxiliary that lost its permission still sees the primary's commands run).
        """
        k0 = math.ceil(t / self.period - 1e-9)
        t_cut = (k0 - 0.5) * self.period  # clear_after drops what is due after this
        for obj, b in self._objects.items():
            gone = [k for k, h in b.held.items() if k >= k0 and not (own_only and h is Held.SHARED)]
            if own_only:
                b.pred.remove_setpoints([_own(k) for k in gone])
            else:
                b.pred.clear_after(t_cut)
            b.shadow.clear_after(t_cut)
            for k in gone:
                del b.held[k]
                b.shared_by.pop(k, None)
            if self.journal is not None:
                self.journal.extend(JournalEntry(now, obj, k, None, None, self.id) for k in gone)

    # -- outputs -------------------------------------------------------------------
    def basis(self, obj: str | None, now: float, *, sole: bool) -> Basis:
        """What the ghost of ``obj`` rests on at ``now``.

        Args:
            sole: The console is the only one that can command the object (its
                single-console group, or the primary): a tick it holds nothing for
                runs nothing, so the ghost rests on known commands throughout.
        """
        b = self._objects.get(obj) if obj is not None else None
        m = None if b is None else b.pred.last_measurement
        if b is None or m is None:
            return Basis(GhostBasis.NONE)
        period = self.period
        k = math.floor(m.t_m / period + 1e-9) + 1  # first tick after the measurement
        k_now = math.floor(now / period + 1e-9)
        k_end = k_now + math.ceil(BASIS_LOOKAHEAD_S / period)
        last_known, gap, guessed = scan_held(b.held, k, k_end, k_now, sole=sole)
        until = None if last_known is None else last_known * period
        if gap is None:
            return Basis(GhostBasis.KNOWN, until)
        kind = GhostBasis.OWN_PLAN if guessed else GhostBasis.HOLD
        return Basis(kind, until, gap * period)


def scan_held(
    held: dict[int, Held], k: int, k_end: int, k_now: int, *, sole: bool
) -> tuple[int | None, int | None, bool]:
    """Ticks ``k..k_end`` of ``held`` as the ghost's basis: ``(last_known, gap, guessed)``.

    A gap is a guessed tick (an own setpoint standing in for a fused command), or an
    empty tick unless the console is the object's ``sole`` commander (then nothing runs
    there, and it knows that). ``last_known`` is the last known tick before the first
    gap (``None``: none); ``gap`` is that first gap when it matters, i.e. the console is
    not the sole commander and the gap is at or before ``k_now`` (else ``None``);
    ``guessed`` says whether a guessed tick lies in ``gap..k_now``.

    The scan covers the loop delay and the plan ahead (several hundred ticks), four
    times a second per console; it stops one tick past the last tick held.
    """
    if held:  # nothing is held past the last key: one empty tick after it settles the scan
        k_end = min(k_end, max(max(held) + 1, k))
    guess = Held.GUESS
    last_known: int | None = None
    first: int | None = None
    while k <= k_end:  # a plain loop: `is` tests beat any hashing of the enum members
        h = held.get(k)
        if h is None or h is guess:
            if h is None and sole:
                k += 1
                continue
            first = k
            break
        last_known = k
        k += 1
    if sole or first is None or first > k_now:
        return last_known, None, False
    return last_known, first, any(held.get(j) is guess for j in range(first, k_now + 1))
