"""Why a virtual run's table is empty: a note printed under ``simulate``'s metrics.

A console commands only inside its sub-task windows, and only once it knows its
delays: its first uplink estimate needs a probe to the arm and its echo back (the
console's loop, ``tau_u + tau_d``), an MM/SS primary also needs the links to the
other consoles before it can set ``tau_T`` (Eqs. 20-22), and a command is planned
``tau_T`` before it runs (Eqs. 12, 23). A window shorter than that (e.g. a 700 s
scenario shortened with ``--duration 60``: 20 s windows against loops of up to
26.5 s) sends nothing, and every error is zero because the arm never moves.
"""

from __future__ import annotations

from mmteleop.scenarios.schema.config import Scenario
from mmteleop.scenarios.scoring.metrics import RunMetrics

__all__ = ["longest_loop_s", "no_commands_note"]


def longest_loop_s(sc: Scenario) -> tuple[str, float]:
    """The console with the longest loop to an object (mean ``tau_u + tau_d`` [s])."""
    loops = {
        c: max(sc.links.spec_of(c, o).base_s + sc.links.spec_of(o, c).base_s for o in sc.object_ids)
        for c in sc.console_ids
    }
    worst = max(loops, key=lambda c: loops[c])
    return worst, loops[worst]


def no_commands_note(sc: Scenario, metrics: RunMetrics, full_s: float | None = None) -> str | None:
    """A sentence on why no console sent a command (None if one did).

    ``sc`` is the scenario as run (its windows already scaled to the run's duration);
    ``full_s`` its unshortened duration [s], if it was shortened.
    """
    if any(cm.sent for cm in metrics.consoles):
        return None
    windows = [s.t_end - s.t_start for s in sc.subtasks]
    shortest = min(windows) if windows else sc.duration_s
    who, loop = longest_loop_s(sc)
    return (
        f"no console sent a command, so every error is 0: a console commands only inside "
        f"its sub-task window (the shortest here is {shortest:.1f} s) once it has measured "
        f"its delays, which takes a round trip to the arm (up to {loop:.1f} s, {who}) and, "
        f"in an MM/SS group, to the other consoles; and a command is planned tau_T before "
        f"it runs. Give every window several loops"
        + (f" (the scenario lasts {full_s:g} s unshortened)." if full_s else ".")
    )
