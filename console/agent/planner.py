"""A console's planning: chunks of setpoints from its operator's intent (Eqs. 12, 23).

While it may command, the console samples its operator's intent on the command
grid, rate-limited inside the velocity limits (:func:`mmteleop.console.rules.planning.track_many`),
and plans chunks of setpoints: tick ``k`` runs at ``t_e = k * period`` and is sent
its lead before (:class:`~mmteleop.console.agent.timing.Timing`). A new ``seq_id`` starts at every
sequence start of the schedule. A chunk goes to the arm (single-console group, or a
console without the method), to the primary (an auxiliary), or into the primary's
own fusion buffer. Consoles that share send their predicted trajectory to the node.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from mmteleop.checks import FloatArray
from mmteleop.console.agent.context import PartContext
from mmteleop.console.agent.intent import IntentSource
from mmteleop.console.agent.settings import REST_LOOKAHEAD_S, REST_TOL_RAD
from mmteleop.console.rules.planning import PlanState, make_command, track_many
from mmteleop.messages import CommandSequence, PredictedTrajectory, StateSample
from mmteleop.parties import Outgoing

EPS = 1e-9  # [ticks] tolerance of the tick arithmetic


@dataclass(slots=True)
class PlannerCounts:
    """What the planner counted (owned by it; the agent shows them read-only)."""

    sent: int = 0  # own setpoints planned (to the arm, to the primary, or to fuse)


@dataclass(slots=True)
class Planned:
    """What :meth:`Planner.plan` did: messages to send, and the primary's own setpoints
    that go into its fusion buffer instead (the agent hands them to the
    :class:`~mmteleop.console.agent.fusion_stream.FusionStream`)."""

    out: list[Outgoing] = field(default_factory=list)
    to_fuse: list[tuple[list[int], FloatArray]] = field(default_factory=list)


class Planner:
    """The chunks a console plans for the objects it commands."""

    def __init__(
        self,
        ctx: PartContext,
        intent: IntentSource,
        sequence_starts: Sequence[float],
        sequence_period_s: float | None = None,
    ) -> None:
        self.me = ctx.me
        self._node_id = ctx.node_id
        self._settings = ctx.settings
        self._view = ctx.view
        self._timing = ctx.timing
        self._book = ctx.book
        self._intent = intent
        self._sent = ctx.sent
        self.counts = PlannerCounts()
        self.sequence_starts = tuple(sorted(sequence_starts))
        self.sequence_period_s = sequence_period_s  # the starts repeat (a looped scenario)
        self._plans: dict[str, PlanState] = {}
        self._seq_no: dict[str, int] = {}  # object -> last sequence number used
        self._stable: dict[str, tuple[str, int]] = {}  # object -> last command stamped t'_E
        self._last_sent: dict[str, tuple[str, int]] = {}  # object -> last command planned
        self._next_share = 0.0

    # -- what the agent asks ----------------------------------------------------------
    def wants_motion(self, obj: str, now: float, s: StateSample | None) -> bool:
        """Does the operator's intent move ``obj`` away from where it is now or soon?
        (``s``: the newest sample of ``obj``, ``None`` before any)"""
        if s is None:
            return True
        times = now + np.arange(0.0, REST_LOOKAHEAD_S, 0.5)
        goal = np.asarray(s.q_goal)
        return bool(np.abs(self._intent.targets(obj, times) - goal).max() > REST_TOL_RAD)

    def settled(self, obj: str) -> bool:
        """Whether the last sequence planned for ``obj`` has been stamped complete and
        stable by the arm (or nothing was planned)."""
        sent = self._last_sent.get(obj)
        return sent is None or self._stable.get(obj) == sent

    def stamp_stable(self, obj: str, seq_id: str, index: int) -> None:
        """The arm stamped ``(seq_id, index)`` of ``obj`` complete and stable."""
        self._stable[obj] = (seq_id, index)

    def clear(self) -> None:
        """Forget every stream (permission lost or given back, new table)."""
        self._plans.clear()

    def re_anchor(self) -> None:
        """Plan the next chunks from the re-anchored prediction (after a refusal)."""
        for ps in self._plans.values():
            ps.last_q = None

    def next_send(self, obj: str, now: float) -> float | None:
        """When the next chunk of ``obj`` is due to be sent (``None``: the window is
        planned to its end; the next table wakes the console)."""
        period = self._settings.command_period_s
        tau_T, ps = self._timing.tau_T(obj), self._plans.get(obj)
        lead = None if tau_T is None else self._timing.lead(tau_T)
        if lead is None or ps is None or ps.next_tick is None:
            return now + period
        table = self._view.table
        if table is None or ps.next_tick * period < table.t_end:
            return ps.next_tick * period - lead
        return None

    # -- the planning rules (also what the plan preview runs) ------------------------
    def first_tick(self, now: float, lead: float) -> int:
        """The first tick a chunk planned at ``now`` can still be sent for: tick ``k`` is
        sent at ``k * period - lead`` (Eqs. 12, 23)."""
        return math.ceil((now + lead) / self._settings.command_period_s - EPS)

    def start_state(self, obj: str, k0: int) -> tuple[FloatArray, FloatArray]:
        """Where a chunk of ``obj`` that starts at tick ``k0`` starts from: the book's
        prediction at the tick before (or at the last sample, if later)."""
        p = self._book.predictor(obj)
        m = p.last_measurement
        assert m is not None, "a chunk starts from a measured state"
        return p.state_at(max((k0 - 1) * self._settings.command_period_s, m.t_m))

    def track(
        self, obj: str, q: FloatArray, v: FloatArray, targets: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """The setpoints (and rates) towards ``targets``, one a tick, inside the velocity
        and acceleration bounds of ``obj`` (:func:`mmteleop.console.rules.planning.track_many`)."""
        vlim = self._book.predictor(obj).arm.limits.velocity
        return track_many(q, v, targets, vlim, self._settings.command_period_s)

    def preview(self, obj: str, target: FloatArray, now: float, n: int) -> tuple[int, FloatArray]:
        """The first tick and ``n`` setpoints the planner would plan now towards a held
        ``target``, after every setpoint the book knows of; nothing is sent or recorded
        (the operator's "Plan")."""
        period = self._settings.command_period_s
        tau_T = self._timing.tau_T(obj) or 0.0
        k0 = self.first_tick(now, self._timing.lead(tau_T) or tau_T)
        last = self._book.predictor(obj).last_setpoint_time()
        if last is not None:
            k0 = max(k0, math.ceil((last + period) / period - EPS))
        q0, v0 = self.start_state(obj, k0)
        qs, _ = self.track(obj, q0, v0, np.tile(target, (n, 1)))
        return k0, qs

    # -- planning ---------------------------------------------------------------------
    def plan(self, now: float, latest: Mapping[str, StateSample]) -> Planned:
        """The chunks due now of every commanded object (``latest``: the newest sample
        of every object)."""
        done = Planned()
        for obj in self._view.commanded():
            done.out += self._plan_object(obj, now, latest.get(obj), done)
        return done

    def _starts_new_sequence(self, t_from: float, t_to: float) -> bool:
        p = self.sequence_period_s
        if p is None:
            return any(t_from < s <= t_to for s in self.sequence_starts)
        # the first repetition s + k p after t_from (k >= 0) falls in (t_from, t_to]
        return any(
            t_from < s + max(0, math.floor((t_from - s) / p) + 1) * p <= t_to
            for s in self.sequence_starts
        )

    def _plan_object(
        self, obj: str, now: float, latest: StateSample | None, done: Planned
    ) -> list[Outgoing]:
        cfg, view = self._settings, self._view
        tau_T = self._timing.tau_T(obj)
        table = view.table
        if tau_T is None or obj not in self._book or table is None:
            return []
        ps = self._plans.setdefault(obj, PlanState())
        g = view.group
        if not view.mm and not self.wants_motion(obj, now, latest):
            ps.next_tick = None  # at rest: nothing to send; restart cleanly when it moves
            return []
        period = cfg.command_period_s
        lead = self._timing.lead(tau_T)
        if lead is None:
            return []  # the link to the primary cannot be bounded yet
        # Tick k is planned to be sent at t_plan(k) = k * period - lead (Eqs. 12, 23).
        first_due = self.first_tick(now, lead)
        if (
            ps.next_tick is None
            or ps.next_tick * period - now < self._timing.reach(obj, lead) - EPS
        ):
            ps.next_tick = first_due
            ps.last_q = None
        k0 = ps.next_tick
        # The permission ends with the sub-task window: nothing is planned to run after
        # it (the arm would drop it at the switch, unseen by the other consoles).
        k_last = math.ceil(table.t_end / period - EPS) - 1
        if k0 > k_last:
            return []  # the window's last tick is planned
        if k0 * period - lead > now + EPS:
            return []  # the next chunk's planned send time has not come
        k1 = min(math.floor((now + cfg.chunk_s + lead) / period + EPS), k_last)
        if ps.last_q is None or self._starts_new_sequence((k0 - 1) * period - lead, now):
            # Sequence ids never repeat in a session: the arm ignores a (seq_id, index)
            # it has seen, also one from an earlier sub-task.
            self._seq_no[obj] = ps.seq_no = self._seq_no.get(obj, 0) + 1
            ps.seq_index = 0
        p = self._book.predictor(obj)
        if ps.last_q is None:
            if p.last_measurement is None:
                return []
            ps.last_q, ps.last_v = self.start_state(obj, k0)
        commanded = view.commanded()
        seq_id = f"{self.me}-{obj}-{ps.seq_no}" if len(commanded) > 1 else f"{self.me}-{ps.seq_no}"
        ks = np.arange(k0, k1 + 1)
        targets = self._intent.targets(obj, (ks * period).astype(np.float64))
        last_v = ps.last_v if ps.last_v is not None else np.zeros_like(ps.last_q)
        qs, vs = self.track(obj, ps.last_q, last_v, targets)
        fuses_here = view.leads_mm and cfg.uses_method
        first_index = ps.seq_index
        tick_list = ks.tolist()
        self._sent.planned(seq_id, first_index, tick_list, now)
        ps.seq_index += len(tick_list)
        ps.last_q, ps.last_v = qs[-1], vs[-1]
        ps.next_tick = k1 + 1
        self._last_sent[obj] = (seq_id, ps.seq_index - 1)
        # Straight to the arm (SM group, no method): what runs. To the primary, or into
        # the primary's fusion buffer: a stand-in for the fused command.
        direct = g is None or not view.mm or not cfg.uses_method
        self._book.plan(obj, tick_list, qs, now, sent=direct)
        self.counts.sent += len(tick_list)
        out: list[Outgoing] = []
        if fuses_here:
            done.to_fuse.append((tick_list, qs))
        else:
            cmds = [
                make_command(first_index + i, q, k * period, now)
                for i, (k, q) in enumerate(zip(tick_list, qs, strict=True))
            ]
            seq = CommandSequence(
                seq_id=seq_id, origin=self.me, object_id=obj, commands=cmds, shared=False
            )
            if direct:
                self._sent.sent(seq_id, first_index, now)
                out.append((obj, seq))  # SM group or no method: straight to the arm
            elif g is not None and g.primary is not None:
                out.append((g.primary, seq))  # Eq. 23: auxiliary commands go to the primary
        if cfg.uses_method and now >= self._next_share:
            self._next_share = now + cfg.share_prediction_s
            out += self._share_prediction(obj, seq_id, now, tick_list[-1] * period)
        return out

    def _share_prediction(self, obj: str, seq_id: str, now: float, t_last: float) -> list[Outgoing]:
        p = self._book.predictor(obj)
        if p.last_measurement is None:
            return []
        t0 = max(now, p.last_measurement.t_m)
        t1 = max(t0, t_last + 1.0)
        traj = p.trajectory(t0, t1, self._settings.predict_step_s)
        msg = PredictedTrajectory(
            console_id=self.me,
            object_id=obj,
            seq_id=seq_id,
            t=traj.t.tolist(),
            q=traj.q.tolist(),
            t_s=now,
            t_E_stable_pred=t1,
        )
        return [(self._node_id, msg)]
