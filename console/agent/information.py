"""Whether a console's information about its object is complete (docs/method.md,
"Real links", incomplete information; docs/console.md, "The panel").

The ghost is the newest measured state rolled forward through the commands the
console expects the arm to run since (docs/method.md, "Shared prediction"). It rests
on two things, and the protocol says when each should be there:

* **the measurement.** The arm measures every ``sample_period_s`` and sends each
  sample down its link at once; the console's downlink estimate ``tau_d`` (Eq. 13,
  a running maximum: no delay seen so far exceeds it) bounds how long a sample
  takes. So the sample after the newest one (measured at ``t_m``) is due by
  ``t_m + sample_period_s + tau_d``. Past that, a sample is missing: lost, held
  in an outage, or later than any delay seen. Either way the console does not know
  what the arm did after ``t_m``.
* **the commands** from ``t_m`` to now (:meth:`mmteleop.console.agent.book.CommandBook.basis`):
  every tick a known command, or, for a console that is not the arm's sole
  commander, a gap (a shared command not received, own plan standing in, or no
  command at all) from some tick on.

The information is *incomplete* while either is missing, *since* the earlier of the
time the next sample became overdue and the first unknown tick. Everything here is
sans-IO: the agent's state and ``now`` in, a value out; the panel only shows it.

What no console can know is that a command it sent is lost on the way up: that shows
only in a later measurement, a loop delay on (the ghost then re-anchors on it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from mmteleop.console.agent.book import Basis, GhostBasis

if TYPE_CHECKING:
    from mmteleop.console.agent.agent import ConsoleAgent

__all__ = ["Information", "assess", "of_agent"]


@dataclass(frozen=True)
class Information:
    """What a console's ghost lacks at one time (:func:`assess`).

    Attributes:
        object_id: The object (``None``: no group object).
        t_m: Measurement time of the newest sample [s] (``None``: none yet).
        overdue_since_s: When the sample after ``t_m`` became overdue [s]
            (``None``: it is not overdue).
        unknown_since_s: Execution time of the first tick whose command is not
            known [s] (``None``: all known).
        own_plan: Whether the ghost follows the console's own plan as a stand-in
            in that gap (else it assumes the arm holds).
    """

    object_id: str | None
    t_m: float | None
    overdue_since_s: float | None = None
    unknown_since_s: float | None = None
    own_plan: bool = False

    @property
    def measured(self) -> bool:
        """Whether there is a measured state at all (else there is no ghost)."""
        return self.t_m is not None

    @property
    def complete(self) -> bool:
        """Whether nothing the ghost rests on is missing."""
        return self.overdue_since_s is None and self.unknown_since_s is None

    @property
    def since_s(self) -> float | None:
        """Since when the information is incomplete [s] (``None``: it is complete)."""
        times = [t for t in (self.overdue_since_s, self.unknown_since_s) if t is not None]
        return min(times) if times else None

    def describe(self) -> str:
        """The status line, e.g. ``information incomplete since 22.6 s: nothing
        measured of g1 after 20.0 s (the next sample was due by 22.6 s)``."""
        if self.t_m is None:
            return "information: no measured state yet"
        if self.complete:
            return "information complete: the newest measurement and every command since"
        parts = []
        if self.overdue_since_s is not None:
            parts.append(
                f"nothing measured of {self.object_id} after {self.t_m:.1f} s "
                f"(the next sample was due by {self.overdue_since_s:.1f} s)"
            )
        if self.unknown_since_s is not None:
            what = "own plan standing in" if self.own_plan else "hold assumed"
            parts.append(f"commands unknown from {self.unknown_since_s:.1f} s ({what})")
        since = self.since_s
        assert since is not None
        return f"**information incomplete** since {since:.1f} s: " + "; ".join(parts)


def assess(
    object_id: str | None,
    basis: Basis,
    t_m: float | None,
    tau_d_s: float | None,
    sample_period_s: float,
    now: float,
) -> Information:
    """What the ghost of ``object_id`` lacks at ``now`` (module docstring).

    Args:
        basis: What the ghost rests on (:meth:`mmteleop.console.agent.agent.ConsoleAgent.basis`).
        t_m: Measurement time of the newest sample of the object [s] (``None``: none).
        tau_d_s: The console's downlink delay estimate from the object [s]
            (``None``: not measured yet; then only a sample's period is allowed).
        sample_period_s: How often the arm measures and sends its state [s].
    """
    if not (sample_period_s > 0 and math.isfinite(sample_period_s)):
        raise ValueError(f"sample_period_s must be a positive number, got {sample_period_s!r}")
    if object_id is None or t_m is None or basis.kind is GhostBasis.NONE:
        return Information(object_id, t_m)
    due = t_m + sample_period_s + (tau_d_s or 0.0)
    overdue = due if now > due else None
    unknown = basis.since_s if basis.kind in (GhostBasis.OWN_PLAN, GhostBasis.HOLD) else None
    return Information(object_id, t_m, overdue, unknown, own_plan=basis.kind is GhostBasis.OWN_PLAN)


def of_agent(agent: ConsoleAgent, now: float, basis: Basis | None = None) -> Information:
    """:func:`assess` for the group object of ``agent`` at ``now`` (``basis``: the
    ghost's basis at ``now`` if the caller has it already)."""
    obj = agent.object_id
    if obj is None or obj not in agent.book:
        return Information(obj, None)
    m = agent.book.predictor(obj).last_measurement
    t_m = None if m is None else m.t_m
    tau_d = agent.delays.get(obj, agent.id)
    basis = basis or agent.basis(now)
    table = agent.table
    if (
        basis.kind is GhostBasis.KNOWN
        and t_m is not None
        and table is not None
        and t_m < table.t_start
        and agent.view.sole_commander
    ):
        # Sole commander of this sub-task, but the ghost still rolls through ticks of
        # the last one, which other consoles may have commanded: there a tick it holds
        # nothing for is not known to run nothing.
        before = agent.book.basis(obj, now, sole=False)
        if before.since_s is not None and before.since_s < table.t_start:
            basis = before
    return assess(obj, basis, t_m, tau_d, agent.settings.sample_period_s, now)
