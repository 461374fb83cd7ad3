"""A console's operator logic c_i (METHOD §5, §6): requests, planning, fusion, prediction.

Theory of operation
-------------------
A sans-IO party (``handle(msg, src, now)``, ``on_timer(now)``, ``next_timer()``)
that plays one operator station:

* Groups and roles. The node's :class:`GroupTable` says which group the console is
  in. In an MM/SS group the primary computes the roles and ``tau_T`` (Eqs. 20-22)
  from its own delay estimates and announces them (:class:`GroupRoles`); the others
  take ``tau_T`` from it. A single-console group uses Eq. 12 with
  ``tau_T = k_p * tau_u``.
* Permission. SM consoles and the primary ask the node; an auxiliary asks the
  primary, which forwards the request and relays the answer (METHOD §6).
  Observers do not command.
* Planning (:mod:`console.agent_planning`). While it may command, the console
  plans chunks of setpoints from its operator's intent with ``t_e`` by Eq. 12 / 23.
* Primary (:mod:`console.agent_primary`): roles and ``tau_T``, forwarding of the
  auxiliaries' requests, fusion (Eq. 24) of its own and the auxiliaries' setpoints,
  and in system mode the group's arbitration.
* Prediction. A :class:`FastPredictor` per group object knows the console's own
  setpoints and replaces them with the fused ones as they arrive; it anchors on the
  newest measured state (lazily, when next asked). A shadow predictor that knows only
  the console's own setpoints gives the no-sharing baseline; the last measured state
  is the naive baseline.
* A console that does not use the shared method (Type 2, METHOD §8) sends its
  own setpoints straight to the arm, shares nothing and fuses nothing, but still
  takes the fused setpoints it receives into its prediction.
* Delays. The console probes the other consoles and the objects, measures the
  downlink passively from every state sample, and reports its row ``T_i``.
"""

from __future__ import annotations

import numpy as np

from console.agent_planning import Planner
from console.agent_primary import Primary
from console.agent_state import (
    REQUEST_POLL_S,
    REQUEST_RETRY_S,
    ROLES_PERIOD_S,
    Outgoing,
)
from console.planning import rejected_ticks
from console.roles import Role
from mmteleop.arbiter import ArbiterEvent, GroupArbiter
from mmteleop.errors import MMTeleopError
from mmteleop.messages import (
    BaseMessage,
    CommandSequence,
    DelayEcho,
    DelayProbe,
    DelayRow,
    Deny,
    ExecutionReport,
    Grant,
    GroupKind,
    GroupRoles,
    GroupTable,
    OperationRequest,
    Queued,
    Rejection,
    RejectReason,
    Release,
    Released,
    ReleaseReason,
    StateSample,
)

__all__ = ["ConsoleAgent"]


class ConsoleAgent(Planner, Primary):
    """Operator station ``c_i`` (sans-IO): messages and timers over the parts it joins."""

    def handle(self, msg: BaseMessage, src: str, now: float) -> list[Outgoing]:
        if self.arbiter is not None:
            self.arbiter.touch(src, now)
            if isinstance(msg, Release) and msg.console_id == src:
                return self._arbitrate(ArbiterEvent.RELEASE, now, console=src)
        if isinstance(msg, StateSample):
            return self._on_sample(msg, now)
        if isinstance(msg, CommandSequence):
            return self._on_commands(msg, src, now)
        if isinstance(msg, DelayProbe):
            self.delays.observe(src, self.id, msg.t_send, now, now)
            return [(src, DelayEcho.answer(msg, t_recv=now, t_reply=now))]
        if isinstance(msg, DelayEcho):
            result = self.prober.on_echo(src, msg.probe_id, msg.t_recv, now, msg.t_reply)
            if result is not None:
                self.delays.observe_probe(result, now)
            return []
        if isinstance(msg, GroupTable):
            return self._on_table(msg, now)
        if isinstance(msg, GroupRoles):
            g = self.group
            # Only the current primary's announcement counts: group ids repeat across
            # sub-tasks, and the old primary's last ones may arrive after the switch.
            if (
                g is not None
                and msg.group_id == g.group_id
                and msg.primary == g.primary
                and msg.primary != self.id
                and src == msg.primary
            ):
                self.roles = msg
            return []
        if isinstance(msg, Grant | Queued | Deny | Released):
            return self._on_answer(msg, now)
        if isinstance(msg, OperationRequest):
            return self._forward_request(msg, src, now)
        if isinstance(msg, Rejection):
            return self._on_rejection(msg, now)
        if isinstance(msg, ExecutionReport):
            self.counts["stable"] += 1
            self._stable[msg.object_id] = (msg.seq_id, msg.index)
            return []
        raise MMTeleopError(f"console {self.id}: unexpected {type(msg).__name__} from {src}")

    def _on_table(self, table: GroupTable, now: float) -> list[Outgoing]:
        resent = self.table is not None and self.table.subtask_index == table.subtask_index
        self.table = table
        self.group = table.group_of_console(self.id)
        if not self._windows or self._windows[-1][0] != table.t_start:
            primaries = {o: g.primary for g in table.groups if g.primary for o in g.objects}
            self._windows.append((table.t_start, table.t_end, primaries))
        self.roles = None
        self.holding = False
        self._requested_at = None
        self._plans.clear()
        self._own.clear()
        self._aux.clear()
        self._joined.clear()
        self._sent_tick = None
        self._fq = None
        if not resent:
            # A new sub-task resets every permission: nothing queued for it will run.
            # (Nobody plans past its window's end, so nothing of the old one is lost.)
            self.book.clear_from(table.t_start, now)
        self.arbiter = None
        if self._system_mode():
            assert self.group is not None
            self.arbiter = GroupArbiter(self.group, self.config.lease_s)
            self._perm_serial = 0
        for obj in self.group.objects if self.group else ():
            self.book.track(obj, self.objects[obj], self.latest.get(obj))
        return []

    def _request(self, now: float) -> list[Outgoing]:
        g = self.group
        if g is None or self.holding:
            return []
        if self._requested_at is not None and now - self._requested_at < REQUEST_RETRY_S:
            return []
        mm = g.group_kind is GroupKind.MM_SS
        if mm and g.primary != self.id and self.role is not Role.AUXILIARY:
            return []
        if not mm and not any(self._wants_motion(obj, now) for obj in g.objects):
            return []  # an SM operator at rest does not ask (it released when done)
        self._requested_at = now
        req = OperationRequest(
            console_id=self.id, group_id=g.group_id, object_ids=list(g.objects), t_s=now
        )
        if self.arbiter is not None:  # §7: the primary is its own node
            return self._arbitrate(ArbiterEvent.REQUEST, now, request=req)
        dst = g.primary if (mm and g.primary != self.id and g.primary) else self.node_id
        return [(dst, req)]

    def _on_answer(self, msg: Grant | Queued | Deny | Released, now: float) -> list[Outgoing]:
        switch = isinstance(msg, Released) and msg.reason is ReleaseReason.SUBTASK_SWITCH
        if (
            self.table is None
            or msg.t_s < self.table.t_start
            or (switch and msg.t_s <= self.table.t_start)
            or (self.group is not None and msg.group_id != self.group.group_id)
        ):
            return []  # an answer about an earlier sub-task, relayed late
        if msg.console_id != self.id:  # the primary relays answers to its auxiliaries
            if isinstance(msg, Grant):
                self._joined.add(msg.console_id)
            elif isinstance(msg, Released):
                self._joined.discard(msg.console_id)
            return [(msg.console_id, msg)]
        self.last_answer = msg
        if isinstance(msg, Grant):
            self.holding = True
            for s in msg.states:  # reload the monitoring model of the other groups' objects
                self._on_sample(s, now, record=False)
        elif isinstance(msg, Released):
            aux = self.role is Role.AUXILIARY
            self.holding = False
            self._requested_at = None
            self._plans.clear()
            # The arm drops this console's queue; an auxiliary's own setpoints were only
            # stand-ins, and the primary's shared commands still run.
            self.book.clear_from(now, now, own_only=aux)
        elif isinstance(msg, Deny):
            self._requested_at = now + 3.0  # back off before asking again
        return []

    def _on_sample(self, s: StateSample, now: float, record: bool = True) -> list[Outgoing]:
        old = self.latest.get(s.object_id)
        if old is not None and old.t_m >= s.t_m:
            return []
        self.latest[s.object_id] = s
        if record and now >= self._next_passive.get(s.object_id, 0.0):
            self._next_passive[s.object_id] = now + self.config.passive_delay_s
            self.delays.observe(s.object_id, self.id, s.t_m, now, now)
        if s.object_id in self.book:
            p = self.book.predictor(s.object_id)
            if (
                record
                and p.last_measurement is not None
                and s.t_m > p.last_measurement.t_m
                and self._on_arrival_grid(s.t_m)
            ):
                self.arrivals.append((s.object_id, s.t_m, p.state_at(s.t_m)[0]))
            self.book.measured(s)  # both predictors anchor lazily, when next asked
        return []

    def _on_arrival_grid(self, t_m: float) -> bool:
        grid = self.arrival_grid_s
        if grid is None:
            return True
        k = t_m / grid
        return abs(k - round(k)) < 1e-6

    def _on_commands(self, seq: CommandSequence, src: str, now: float) -> list[Outgoing]:
        g = self.group
        if g is None or seq.object_id not in g.objects:
            return []
        if seq.shared and seq.origin != self.id:
            return self._on_shared(seq, src, now)
        if g.primary == self.id and not seq.shared and self.config.uses_method:
            period = self.config.command_period_s
            self._aux_seen[src] = now
            for c in seq.commands:
                k = round(c.t_e / period)
                if self._sent_tick is not None and k <= self._sent_tick:
                    self.aux_late[src] += 1
                else:
                    self._aux[src][k] = np.asarray(c.q)
            if self._fuses():
                out = self._fuse_and_send(now)
                self._next_wake = self._wake_time(now)
                return out
        return []

    def _on_shared(self, seq: CommandSequence, src: str, now: float) -> list[Outgoing]:
        """Shared intent: the fused commands replace this console's own stand-ins.

        Only the primary's commands for its own window count: the arm dropped, at the
        sub-task switch, whatever an earlier primary had queued for later, and it
        never took another console's "shared" commands at all.
        """
        via_node = self.config.share_route == "node" and src == self.node_id
        sender = seq.origin if via_node else src
        if sender != seq.origin or seq.object_id not in self.book:
            return []
        period = self.config.command_period_s
        obj = seq.object_id
        ticks: list[int] = []
        qs: list[list[float]] = []
        for c in seq.commands:
            if self._window_primary(obj, c.t_e) == sender:
                ticks.append(round(c.t_e / period))
                qs.append(c.q)
        if ticks:
            self.book.share(obj, ticks, np.asarray(qs, dtype=np.float64), now, sender)
        return []

    def _on_rejection(self, rej: Rejection, now: float) -> list[Outgoing]:
        self.counts["rejected"] += 1
        late = rej.reason is RejectReason.LATE
        if late:
            self.counts["late"] += 1
            sent = self._sent_time(rej.seq_id, rej.index)
            if sent is not None and rej.rejected_by in self.objects:
                # A late arrival is an uplink delay sample the probes missed: it raises
                # the estimate (and so tau_T) like a probe would (Eq. 13/16), and it
                # is the freshest known sample of the link's drift.
                self.delays.observe_delay(
                    self.id, rej.rejected_by, max(0.0, rej.t_s - sent), now, sent_at=sent
                )
        if late or rej.reason is RejectReason.TOO_FAST:
            # Re-plan the next chunk (own and fused) from the re-anchored prediction.
            for ps in self._plans.values():
                ps.last_q = None
            self._fq = None
        obj = rej.rejected_by if rej.rejected_by in self.book else self.object_id
        if rej.seq_id is not None and obj is not None:
            ticks = rejected_ticks(self._seq_tick, rej.seq_id, rej.index)
            self.book.forget(obj, ticks, now)
        return []

    def on_timer(self, now: float) -> list[Outgoing]:
        out: list[Outgoing] = []
        for probe in self.prober.poll(now):
            msg = DelayProbe(
                sender=self.id, receiver=probe.dst, probe_id=probe.probe_id, t_send=probe.t_send_s
            )
            out.append((probe.dst, msg))
        if now >= self._next_row:
            self._next_row = now + self.config.row_period_s
            out.append((self.node_id, self._row(now)))
        g = self.group
        if self.arbiter is not None:
            self.arbiter.touch(self.id, now)
            end = self.arbiter.next_expiry()
            if end is not None and end <= now:
                out += self._arbitrate(ArbiterEvent.EXPIRE, now)
        if g is not None:
            if self._is_primary_mm() and now >= self._next_roles:
                self._next_roles = now + ROLES_PERIOD_S
                out += self._announce_roles(now)
            out += self._request(now)
            if self.holding and self.role in (Role.PRIMARY, Role.AUXILIARY):
                out += self._plan(now)
            if self._fuses():
                out += self._fuse_and_send(now)
        self._next_wake = self._wake_time(now)
        return out

    def _wake_time(self, now: float) -> float:
        """When this console next has something to do (timers are events, not polls)."""
        cfg = self.config
        period = cfg.command_period_s
        times = [self.prober.next_due_s, self._next_row]
        if self.group is not None:
            if self._is_primary_mm():
                times.append(self._next_roles)
            if not self.holding:
                times.append(now + REQUEST_POLL_S)
            elif self.role in (Role.PRIMARY, Role.AUXILIARY):
                for obj in self._commanded():
                    tau_T, ps = self.tau_T(obj), self._plans.get(obj)
                    lead = None if tau_T is None else self._lead(tau_T)
                    if lead is None or ps is None or ps.next_tick is None:
                        times.append(now + period)
                    elif self.table is None or ps.next_tick * period < self.table.t_end:
                        times.append(ps.next_tick * period - lead)
                    # else: the window is planned to its end; the next table wakes us
            pending = [min(d) for d in (self._own, *self._aux.values()) if d]
            reach = self._fusion_reach() if self._fuses() else None
            if pending and reach is not None:
                times.append(min(pending) * period - reach)  # the tick's deadline
        t = min(times)
        return max(t, now + 1e-6) if t <= now else t

    def _row(self, now: float) -> DelayRow:
        d = self.delays
        to_c = {
            k: v for k in self.consoles if k != self.id and (v := d.get(self.id, k)) is not None
        }
        to_o = {g: v for g in self.objects if (v := d.get(self.id, g)) is not None}
        from_o = {g: v for g in self.objects if (v := d.get(g, self.id)) is not None}
        return DelayRow(
            console_id=self.id,
            t_m=now,
            to_consoles=to_c,
            to_objects=to_o,
            from_objects=from_o,
            to_node=d.get(self.id, self.node_id),
        )
