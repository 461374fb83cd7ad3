"""The console panel's texts: what the ghost rests on, the clock, the delays, the answers.

Everything here turns the agent's and the client's state into words for an
operator, for one refresh of :class:`~mmteleop.console.app.controls.ConsolePanel`
(:func:`panel_view`); nothing here draws or talks to the network.

The status panel reads, top to bottom (:func:`status_markdown`):

* **ghost**: what the predicted-now ghost rests on
  (:meth:`mmteleop.console.agent.book.Basis.describe`);
* **information**: whether the ghost's information is complete, and if not since
  when and what is missing (:mod:`mmteleop.console.agent.information`: a measurement overdue, or
  commands unknown);
* **clock**: session time, and this console's clock against the server's
  (:func:`clock_text`): the server's wall clock minus this machine's, in ms, with
  the bound of the time-sync exchange (± half its round trip, docs/method.md
  "Time base"), so two processes on one machine read about ``+0.0 ms ± 0.2 ms``;
* **delays** in seconds (:func:`delays_text`): to and from the arm (``tau_u``,
  ``tau_d``), the loop ``tau_T``, the other consoles of the group, the node;
* the method's parameters (``k_p``, ``R``), the sub-task, and the counts.
"""

from __future__ import annotations

import numpy as np

from mmteleop.console.agent import information
from mmteleop.console.agent.book import Basis, GhostBasis
from mmteleop.console.app.client import ClientStats
from mmteleop.console.app.controls import PanelView
from mmteleop.console.operators.operator import HumanAgent
from mmteleop.messages import Deny, Grant, GroupKind, GroupRole, Queued, Released


def known_ahead(b: Basis, now: float) -> float:
    """How far ahead of ``now`` the ghost's commands are known [s]; negative: for how
    long it has rested on stand-ins (own plan, or hold assumed)."""
    if b.kind is GhostBasis.KNOWN:
        return max(0.0, (b.known_until_s or now) - now)
    return -(now - (b.since_s if b.since_s is not None else now))


def describe_answer(msg: object | None) -> str:
    """The node's latest answer in words (shown under "Request control")."""
    if msg is None:
        return "node: *no request yet*"
    if isinstance(msg, Grant):
        return f"node: **granted** {', '.join(msg.object_ids)} (lease {msg.lease_s:g} s)"
    if isinstance(msg, Queued):
        return f"node: **queued**, position {msg.position} in {msg.group_id}"
    if isinstance(msg, Deny):
        return f"node: **denied** ({msg.reason.value}): {msg.detail}"
    if isinstance(msg, Released):
        return f"node: **released** ({msg.reason.value})"
    return f"node: {type(msg).__name__}"


def arm_label(obj: str, age_s: float, monitor: bool, basis: Basis, now: float, *, own: bool) -> str:
    """An arm's label: ``g1: measured 2.1 s ago · ghost: all commands known up to +3.2 s``
    (``own``: the console's group object, whose ghost says what it rests on)."""
    text = f"{obj}{' (monitoring)' if monitor else ''}: measured {age_s:.1f} s ago"
    if own and basis.kind is not GhostBasis.NONE:
        text += f" · ghost: {basis.describe(now)}"
    return text


def seconds(v: float | None, digits: int = 2) -> str:
    """A delay for the panel: ``2.51 s``, or ``-`` while unknown."""
    return "-" if v is None or not np.isfinite(v) else f"{v:.{digits}f} s"


def clock_text(stats: ClientStats) -> str:
    """This console's clock against the server's, e.g. ``+0.1 ms ± 0.3 ms``.

    The offset is the server's wall clock minus this machine's (both Unix time), as
    the last time-sync exchange saw it; the bound is half that exchange's round trip.
    Without the server's wall clock (a virtual-time server) only the bound is known.
    """
    err = "" if stats.sync_error_s is None else f" ± {stats.sync_error_s * 1e3:.1f} ms"
    if stats.wall_offset_s is None:
        return "not synchronised yet" if stats.sync_error_s is None else f"synchronised{err}"
    return f"{stats.wall_offset_s * 1e3:+.1f} ms{err}"


def delays_text(agent: HumanAgent, now: float) -> str:
    """The delays this console knows, in seconds, named for an operator."""
    obj = agent.object_id
    parts = []
    if obj is not None:
        parts.append(f"to {obj} {seconds(agent.delays.get(agent.id, obj))}")
        parts.append(f"from {obj} {seconds(agent.delays.get(obj, agent.id))}")
    parts.append(f"**loop tau_T {seconds(agent.tau_T())}**")
    row = agent.delays.console_row(agent.id, now)
    peers = [f"{k} {seconds(v)}" for k, v in row.consoles_s.items() if k != agent.id]
    if peers:
        parts.append("consoles " + ", ".join(peers))
    parts.append(f"node {seconds(row.node_s)}")
    return " · ".join(parts)


def share_ratio(agent: HumanAgent) -> float | None:
    """``R``: the mean delay to the group's other consoles over the loop ``tau_u + tau_d``."""
    obj = agent.object_id
    if obj is None:
        return None
    tau_u, tau_d = agent.delays.get(agent.id, obj), agent.delays.get(obj, agent.id)
    peers = [c for c in (agent.group.consoles if agent.group else ()) if c != agent.id]
    tau_c = [v for c in peers if (v := agent.delays.get(agent.id, c)) is not None]
    if not tau_c or tau_u is None or tau_d is None or tau_u + tau_d <= 0:
        return None
    return float(np.mean(tau_c)) / (tau_u + tau_d)


def status_markdown(
    agent: HumanAgent,
    now: float,
    basis: Basis,
    stats: ClientStats,
    *,
    loop_hz: float,
    scripted: str | None = None,
) -> str:
    """The status panel (see module doc); ``scripted``: the behaviour driving the console."""
    k_p = agent.roles.k_p if agent.roles is not None else agent.settings.k_p
    ratio = share_ratio(agent)
    sub = agent.table.subtask_index if agent.table else "-"
    driver = f"scripted operator ({scripted}) · " if scripted else ""
    fused = fusion_text(agent)
    return (
        (f"{fused}\n\n" if fused else "")
        + f"**ghost** rests on: {basis.describe(now)}\n\n"
        + f"{information.of_agent(agent, now, basis).describe()}\n\n"
        f"**clock**: session t = {now:.1f} s · offset to the server {clock_text(stats)}\n\n"
        f"**delays**: {delays_text(agent, now)}\n\n"
        f"{driver}sub-task {sub} · k_p {'auto' if not k_p else f'{k_p:.3f}'} · "
        f"R {'-' if ratio is None else f'{ratio:.2f}'}\n\n"
        f"sent {agent.counts.sent} setpoints · rejected {agent.counts.rejected} "
        f"(late {agent.counts.late}) · fused {agent.counts.fused} · "
        f"loop {loop_hz:.0f} Hz\n\n"
        f"{GLOSSARY}"
    )


GLOSSARY = (
    "<small>*tau_T*: how long before its execution time a command is sent, so that it "
    "reaches the arm in time (Eqs. 12, 21) · *k_p*: tau_T over the delay to the arm "
    "(Eq. 21) · *R*: the mean delay to the group's other consoles over this console's "
    "loop to the arm and back (tau_u + tau_d) · *MM/SS*: several consoles share one "
    "object (*SM/SS*: one console, one object; *SM/MS*: one console, several objects) · "
    "the ghost (blue) is the arm predicted now, pale while its information is incomplete; "
    "the grey arm is the last measurement, as old as the delay back</small>"
)
"""What the status panel's symbols mean, shown under it (docs/method.md)."""


def fusion_text(agent: HumanAgent) -> str | None:
    """An auxiliary's line: its commands are fused by the primary with which weight
    (Eq. 24), and what the fused result (the green arm) is doing."""
    g = agent.group
    if agent.role is not GroupRole.AUXILIARY or g is None or g.primary is None:
        return None
    roles = agent.roles.roles if agent.roles is not None else {}
    commanders = [
        c for c in g.consoles if roles.get(c) in (GroupRole.PRIMARY, GroupRole.AUXILIARY)
    ] or [agent.id, g.primary]
    total = sum(agent.weights.get(c, 1.0) for c in commanders)
    share = agent.weights.get(agent.id, 1.0) / total if total > 0 else 0.0
    line = (
        f"**fused**: your Send is not sent to the arm alone: primary {g.primary} fuses it "
        f"with the others' commands (Eq. 24), your weight {share:.2f} of "
        f"{len(commanders)} commanding consoles"
    )
    obj = agent.object_id
    sh = agent.shared.get(obj) if obj is not None else None
    mine = agent.behaviours.get(obj) if obj is not None else None
    if sh is not None and mine is not None and len(sh.q):
        gap = float(np.degrees(np.abs(sh.q[-1] - mine.current).max()))
        line += (
            f"; the fused result (green arm, from {', '.join(sh.fused_from) or sh.origin}) "
            f"ends {gap:.1f} deg from your target at its widest joint"
        )
    return line


def group_text(agent: HumanAgent) -> str:
    """The console's group for the badge: ``G1 (mm_ss, primary c1)``."""
    g = agent.group
    if g is None:
        return "-"
    primary = f", primary {g.primary}" if g.group_kind is GroupKind.MM_SS else ""
    return f"{g.group_id} ({g.group_kind.value}{primary})"


def panel_view(
    agent: HumanAgent,
    now: float,
    stats: ClientStats,
    *,
    estop: str | None,
    loop_hz: float,
    scripted: str | None = None,
    ended_at: float | None = None,
) -> PanelView:
    """One refresh of the panel; a scripted console (``scripted``) is only watched.

    ``ended_at``: the scenario's ``duration_s`` [s]; from then on the session has
    ended (the server refuses commands and requests) and the panel says so."""
    if ended_at is not None and now >= ended_at:
        return ended_view(agent, now, ended_at, estop)
    role = agent.role
    commanding = role in (GroupRole.PRIMARY, GroupRole.AUXILIARY)
    person = scripted is None
    answer = describe_answer(agent.last_answer)
    if agent.relaying:  # an MM/SS primary whose operator has not asked
        answer += " · relaying the auxiliaries' commands for the group (Request control to join)"
    return PanelView(
        console_id=agent.id,
        role=role.value,
        group=group_text(agent),
        holding=agent.holding,
        may_request=person and agent.may_request and estop is None,
        may_release=person and (agent.holding or agent.want_control),
        may_send=person and agent.may_send and estop is None,
        may_edit=person and (commanding or agent.group is None),
        answer=answer,
        status_md=status_markdown(
            agent, now, agent.basis(now), stats, loop_hz=loop_hz, scripted=scripted
        ),
        estop=estop,
    )


def ended_text(ended_at: float) -> str:
    """What every view of a session says once it has ended."""
    return f"session ended at {ended_at:g} s"


def ended_view(agent: HumanAgent, now: float, ended_at: float, estop: str | None) -> PanelView:
    """The panel after the session's end: nothing to request, send or edit."""
    text = ended_text(ended_at)
    return PanelView(
        console_id=agent.id,
        role=agent.role.value,
        group=group_text(agent),
        holding=False,
        may_request=False,
        may_release=False,
        may_send=False,
        may_edit=False,
        answer=f"**{text}** (the scenario's duration_s): the server refuses commands now",
        status_md=f"**{text}**; it is {now:.1f} s. Start a new session to operate again.",
        estop=estop,
        ended=text,
    )
