"""What a primary console does for its MM/SS group (METHOD §6, §7).

* Roles (Eqs. 20-22): from its own delay estimates it computes the roles and
  ``tau_T`` and announces them (:class:`GroupRoles`) every second, or when they change.
* Requests: an auxiliary asks the primary, which forwards the request to the node
  (observers are refused) and relays the answer.
* Fusion (Eq. 24): the primary keeps its own and the auxiliaries' setpoints per tick;
  a tick is sent as soon as the primary's own setpoint and every recently active
  auxiliary's are in, and at the latest when it must leave to reach the arm and
  every auxiliary (Eq. 20) before it runs (a bound of the slowest of those links).
  The primary plans its own ticks at ``t_e - tau_T`` (Eq. 23) and auxiliaries plan
  theirs to be at the primary by then, so a tick is normally complete, and fused
  and forwarded, at once. The fused chunk, passed through the same speed/acceleration
  bounds as any plan, goes to the object and, as shared intent, to the other group
  consoles. Auxiliary setpoints for a tick already sent are late.
* System mode (§7, ``arbiter = "primary"``): the primary arbitrates its group itself
  (a local :class:`~mmteleop.arbiter.GroupArbiter`) and tells the object who may command.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from console.agent_state import AgentState
from console.fusion import fuse
from console.planning import make_command, track_many
from console.roles import assign_roles, assign_roles_system
from mmteleop.arbiter import ArbiterEvent, DecisionKind
from mmteleop.checks import FloatArray
from mmteleop.errors import MMTeleopError, ProtocolError
from mmteleop.messages import (
    BaseMessage,
    Command,
    CommandSequence,
    Deny,
    DenyReason,
    Grant,
    GroupRoles,
    OperationRequest,
    Permission,
    Queued,
    Released,
)
from mmteleop.parties import Outgoing


class Primary(AgentState):
    """The primary's part of :class:`console.agent.ConsoleAgent`."""

    def _system_mode(self) -> bool:
        """MM/SS system (§7): this primary arbitrates its group instead of the node."""
        return self.config.arbiter == "primary" and self._is_primary_mm()

    def _arbitrate(self, event: ArbiterEvent, now: float, **kw: Any) -> list[Outgoing]:
        """Run the local arbiter; answer the consoles and tell the object who may command."""
        arb, g = self.arbiter, self.group
        if arb is None or g is None:
            return []
        try:
            decisions = arb.handle(event, now, **kw)
        except ProtocolError:
            return []  # e.g. a duplicate release: nothing changes
        out: list[Outgoing] = []
        for d in decisions:
            if d.kind is DecisionKind.GRANT:
                msg: BaseMessage = Grant(
                    console_id=d.console,
                    group_id=g.group_id,
                    object_ids=list(g.objects),
                    t_s=now,
                    lease_s=arb.lease_s,
                )
            elif d.kind is DecisionKind.QUEUED:
                msg = Queued(
                    console_id=d.console, group_id=g.group_id, position=d.position, t_s=now
                )
            elif d.kind is DecisionKind.RELEASED and d.reason is not None:
                msg = Released(console_id=d.console, group_id=g.group_id, reason=d.reason, t_s=now)
            else:
                continue
            if d.console == self.id:
                out += self._on_answer(msg, now)  # type: ignore[arg-type]
            else:
                out.append((d.console, msg))
        self._perm_serial += 1
        perm = Permission(
            object_id=g.objects[0], consoles=arb.permitted(), t_s=now, serial=self._perm_serial
        )
        return [*out, (g.objects[0], perm)]

    def _announce_roles(self, now: float) -> list[Outgoing]:
        g = self.group
        obj = self.object_id
        if g is None or obj is None:
            return []
        tau_pu = self.delays.get(self.id, obj)
        others = [c for c in g.consoles if c != self.id]
        tau_pq = {c: self.delays.get(self.id, c) for c in others}
        if tau_pu is None or not tau_pu > 0 or any(v is None for v in tau_pq.values()):
            return []
        tau_p = {c: float(v) for c, v in tau_pq.items() if v is not None}
        k_p = self.config.k_p or 1.0 + max(max(tau_p.values()), 1e-3) / tau_pu
        floor = self._floor(obj, tau_pu)
        if floor is None:
            return []  # no bound of the uplink yet: no threshold, nothing planned
        assign = assign_roles_system if self.arbiter is not None else assign_roles  # Eq. 27
        try:
            ra = assign(self.id, g.consoles, tau_p, tau_pu, k_p, floor_s=floor)
        except MMTeleopError:
            k_auto = 1.0 + max(max(tau_p.values()), 1e-3) / tau_pu
            ra = assign_roles(self.id, g.consoles, tau_p, tau_pu, k_auto, floor_s=floor)
        old = self.roles
        roles = {c: ra.role_of(c).name.lower() for c in g.consoles}
        changed = old is None or old.roles != roles or abs(old.tau_T_s - ra.tau_T_s) > 0.05
        if not changed and now - self._last_roles_sent < 5.0:
            return []
        self.roles = GroupRoles(
            group_id=g.group_id,
            primary=self.id,
            roles=roles,
            k_p=ra.k_p,
            tau_T_s=ra.tau_T_s,
            t_s=now,
        )
        self._last_roles_sent = now
        return [(c, self.roles) for c in others]

    def _forward_request(self, req: OperationRequest, src: str, now: float) -> list[Outgoing]:
        g = self.group
        if g is None or g.primary != self.id or req.console_id != src:
            return []
        if self.roles is not None and self.roles.roles.get(src) == "observer":
            deny = Deny(
                console_id=src,
                group_id=g.group_id,
                reason=DenyReason.OBSERVER,
                detail=f"{src} is an observer of {g.group_id} (Eq. 20: tau_p^q >= "
                f"tau_T = {self.roles.tau_T_s:.3f} s) and may not command",
                t_s=now,
            )
            return [(src, deny)]
        if self.arbiter is not None:
            return self._arbitrate(ArbiterEvent.REQUEST, now, request=req)
        return [(self.node_id, req)]

    def _fuse_and_send(self, now: float) -> list[Outgoing]:
        obj = self.object_id
        g = self.group
        if obj is None or g is None or not (self._own or any(self._aux.values())):
            return []
        cfg = self.config
        period = cfg.command_period_s
        reach = self._fusion_reach()
        if reach is None:
            return []
        active = [
            c for c, t in self._aux_seen.items() if now - t <= cfg.active_aux_s and c in g.consoles
        ]
        # Every tick someone planned is sent, in order: the primary's own, and
        # auxiliary-only ticks (forwarded unchanged, e.g. before the primary's stream
        # starts after a hand-over), so no console waits for a command that never comes.
        ready: list[int] = []
        wanted = set(self._own)
        for c in active:
            wanted.update(self._aux[c])
        for k in sorted(wanted):
            complete = k in self._own and all(k in self._aux[c] for c in active)
            if complete or now >= k * period - reach - 1e-9:
                ready.append(k)
            else:
                break
        if not ready:
            return []
        own = {k: self._own.pop(k) for k in ready if k in self._own}
        streams: dict[str, dict[int, FloatArray]] = {self.id: own}
        for c, cmds in self._aux.items():
            mine = {k: cmds.pop(k) for k in ready if k in cmds}
            if mine:
                streams[c] = mine
        weights = {c: self.weights.get(c, 1.0) for c in streams}
        result = fuse(self.id, streams, weights)
        self._sent_tick = max(ready) if self._sent_tick is None else max(self._sent_tick, *ready)
        for c in list(self._aux):  # anything older than what was sent can only be late now
            stale = [k for k in self._aux[c] if k <= self._sent_tick]
            for k in stale:
                del self._aux[c][k]
                self.aux_late[c] += 1
        self._fused_no += 1
        contributors: set[str] = set()
        fused: list[Command] = []
        p = self.book.predictor(obj)
        ticks = result.ticks.tolist()
        if self._fq is None or self._fq_tick != ticks[0] - 1:
            t0 = (ticks[0] - 1) * period
            anchor = p.last_measurement.t_m if p.last_measurement else t0
            self._fq, self._fv = p.state_at(max(t0, anchor))
        vlim = p.arm.limits.velocity
        # Safety stage: the fused stream stays inside the same speed/acceleration
        # bounds as each console's own plan, also when contributors join or leave.
        fv0 = self._fv if self._fv is not None else np.zeros_like(self._fq)
        fq, fv = track_many(self._fq, fv0, np.asarray(result.commands), vlim, period)
        self._fq, self._fv = fq[-1], fv[-1]
        sid = f"{self.id}-F{self._fused_no}"
        for i, (k, who) in enumerate(zip(ticks, result.contributors, strict=True)):
            if len(who) > 1:
                self.counts["fused"] += 1
            contributors.update(who)
            fused.append(make_command(i, fq[i], k * period, now))
            self._seq_tick[(sid, i)] = k
        self._fq_tick = ticks[-1]
        seq = CommandSequence(
            seq_id=f"{self.id}-F{self._fused_no}",
            origin=self.id,
            object_id=obj,
            commands=fused,
            shared=True,
            fused_from=sorted(contributors),
        )
        self.book.share(obj, ticks, fq, now, self.id)  # its own fused stream is what runs
        self._note_sent(sid, 0, now)
        out: list[Outgoing] = [(obj, seq)]
        others = [c for c in g.consoles if c != self.id]
        if cfg.share_route == "node":
            out.append((self.node_id, seq))
        else:
            out += [(c, seq) for c in others]
        return out
