"""A console's planning: chunks of setpoints from its operator's intent (Eqs. 12, 23).

While it may command, the console samples its operator's intent (a
:mod:`behaviour <console.behaviours>`) on the 50 ms grid, rate-limited inside the
velocity limits, and plans chunks of setpoints whose ``t_e`` follow Eq. 12 / 23
(primary: ``t_plan + tau_T``; auxiliary: ``t_plan + dt_p + tau_T``). A new ``seq_id``
starts at every sequence start of the schedule. The chunk goes to the arm (SM group,
Type 2 console), to the primary (auxiliary), or into the primary's own fusion buffer.
An SM operator at rest releases once its last sequence is complete and stable
(METHOD §5 step 5). Sharing consoles send their predicted trajectory to the node (σ).
"""

from __future__ import annotations

import math

import numpy as np

from console.agent_state import REST_LOOKAHEAD_S, REST_TOL_RAD, AgentState
from console.planning import PlanState, make_command, track_many
from mmteleop.messages import CommandSequence, GroupKind, PredictedTrajectory, Release
from mmteleop.parties import Outgoing


class Planner(AgentState):
    """The planning part of :class:`console.agent.ConsoleAgent`."""

    def _starts_new_sequence(self, t_from: float, t_to: float) -> bool:
        return any(t_from < s <= t_to for s in self._seq_starts)

    def _plan(self, now: float) -> list[Outgoing]:
        out: list[Outgoing] = []
        for obj in self._commanded():
            out += self._plan_object(obj, now)
        return out + self._release_if_done(now)

    def _wants_motion(self, obj: str, now: float) -> bool:
        """Does the operator's intent move ``obj`` away from where it is now or soon?"""
        s = self.latest.get(obj)
        if s is None:
            return True
        times = now + np.arange(0.0, REST_LOOKAHEAD_S, 0.5)
        goal = np.asarray(s.q_goal)
        return bool(np.abs(self.behaviours[obj].targets(times) - goal).max() > REST_TOL_RAD)

    def _release_if_done(self, now: float) -> list[Outgoing]:
        """SM groups (METHOD §5 step 5): release once every sequence is complete and
        stable and the operator's intent is at rest."""
        g = self.group
        if g is None or g.group_kind is GroupKind.MM_SS or not self.holding:
            return []
        for obj in g.objects:
            if self._wants_motion(obj, now):
                return []
            sent = self._last_sent.get(obj)
            if sent is not None and self._stable.get(obj) != sent:
                return []  # the last sequence has not been stamped complete-and-stable
        self.holding = False
        self._requested_at = None
        self._plans.clear()
        self.releases += 1
        return [(self.node_id, Release(console_id=self.id, group_id=g.group_id, t_s=now))]

    def _plan_object(self, obj: str, now: float) -> list[Outgoing]:
        cfg = self.config
        tau_T = self.tau_T(obj)
        if tau_T is None or obj not in self.book or self.table is None:
            return []
        ps = self._plans.setdefault(obj, PlanState())
        g = self.group
        if (
            g is not None
            and g.group_kind is not GroupKind.MM_SS
            and not self._wants_motion(obj, now)
        ):
            ps.next_tick = None  # at rest: nothing to send; restart cleanly when it moves
            return []
        period = cfg.command_period_s
        lead = self._lead(tau_T)
        if lead is None:
            return []  # the link to the primary cannot be bounded yet
        # Tick k is planned to be sent at t_plan(k) = k * period - lead (Eqs. 12, 23).
        first_due = math.ceil((now + lead) / period - 1e-9)
        if ps.next_tick is None or ps.next_tick * period - now < self._reach(obj, lead) - 1e-9:
            ps.next_tick = first_due
            ps.last_q = None
        k0 = ps.next_tick
        # The permission ends with the sub-task window: nothing is planned to run after
        # it (the arm would drop it at the switch, unseen by the other consoles).
        k_last = math.ceil(self.table.t_end / period - 1e-9) - 1
        if k0 > k_last:
            return []  # the window's last tick is planned
        if k0 * period - lead > now + 1e-9:
            return []  # the next chunk's planned send time has not come
        k1 = min(math.floor((now + cfg.chunk_s + lead) / period + 1e-9), k_last)
        if ps.last_q is None or self._starts_new_sequence((k0 - 1) * period - lead, now):
            # Sequence ids never repeat in a session: the arm ignores a (seq_id, index)
            # it has seen, also one from an earlier sub-task.
            self._seq_no[obj] = ps.seq_no = self._seq_no.get(obj, 0) + 1
            ps.seq_index = 0
        p = self.book.predictor(obj)
        if ps.last_q is None:
            if p.last_measurement is None:
                return []
            ps.last_q, ps.last_v = p.state_at(max((k0 - 1) * period, p.last_measurement.t_m))
        seq_id = (
            f"{self.id}-{obj}-{ps.seq_no}"
            if len(self._commanded()) > 1
            else f"{self.id}-{ps.seq_no}"
        )
        ks = np.arange(k0, k1 + 1)
        targets = self.behaviours[obj].targets((ks * period).astype(np.float64))
        last_v = ps.last_v if ps.last_v is not None else np.zeros_like(ps.last_q)
        qs, vs = track_many(ps.last_q, last_v, targets, p.arm.limits.velocity, period)
        g = self.group
        fuses_here = (
            g is not None
            and g.group_kind is GroupKind.MM_SS
            and cfg.uses_method
            and g.primary == self.id
        )
        first_index = ps.seq_index
        tick_list = ks.tolist()
        for k in tick_list:
            self._seq_tick[(seq_id, ps.seq_index)] = k
            ps.seq_index += 1
        ps.last_q, ps.last_v = qs[-1], vs[-1]
        ps.next_tick = k1 + 1
        self._last_sent[obj] = (seq_id, ps.seq_index - 1)
        # Straight to the arm (SM group, Type 2): what runs. To the primary, or into the
        # primary's fusion buffer: a stand-in for the fused command.
        direct = g is None or g.group_kind is not GroupKind.MM_SS or not cfg.uses_method
        self.book.plan(obj, tick_list, qs, now, sent=direct)
        self.counts["sent"] += len(tick_list)
        out: list[Outgoing] = []
        if fuses_here:
            # The primary's own chunk goes into its fusion buffer, not onto the wire.
            for k, q in zip(tick_list, qs, strict=True):
                if self._sent_tick is not None and k <= self._sent_tick:
                    self.counts["skipped"] += 1  # already sent (forwarded at its deadline)
                else:
                    self._own[k] = q
        else:
            cmds = [
                make_command(first_index + i, q, k * period, now)
                for i, (k, q) in enumerate(zip(tick_list, qs, strict=True))
            ]
            seq = CommandSequence(
                seq_id=seq_id, origin=self.id, object_id=obj, commands=cmds, shared=False
            )
            if direct:
                self._note_sent(seq_id, first_index, now)
                out.append((obj, seq))  # SM group or Type 2: straight to the arm
            elif g is not None and g.primary is not None:
                out.append((g.primary, seq))  # Eq. 23: auxiliary commands go to the primary
        if cfg.uses_method and now >= self._next_share:
            self._next_share = now + cfg.share_prediction_s
            out += self._share_prediction(obj, seq_id, now, tick_list[-1] * period)
        return out

    def _share_prediction(self, obj: str, seq_id: str, now: float, t_last: float) -> list[Outgoing]:
        p = self.book.predictor(obj)
        if p.last_measurement is None:
            return []
        t0 = max(now, p.last_measurement.t_m)
        t1 = max(t0, t_last + 1.0)
        traj = p.trajectory(t0, t1, self.config.predict_step_s)
        msg = PredictedTrajectory(
            console_id=self.id,
            object_id=obj,
            seq_id=seq_id,
            t=traj.t.tolist(),
            q=traj.q.tolist(),
            t_s=now,
            t_E_stable_pred=t1,
        )
        return [(self.node_id, msg)]
