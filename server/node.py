"""The mediation node S (METHOD §2, §5): grouping, requests, state sets, delays.

Theory of operation
-------------------
The node is a sans-IO object: :meth:`MediationNode.handle` takes one message with
its sender and ``now`` and returns the messages to send; :meth:`on_timer` does the
periodic work; :meth:`next_timer` says when it next needs to be woken.

* Sub-tasks. At each window start of the :class:`SubtaskSchedule` the node closes
  the old groups (every holder released with reason ``subtask_switch``), groups the
  new assignment (Eqs. 1-3) and sends the :class:`GroupTable` to every console.
* Requests (Eqs. 17-19). Each group has a :class:`GroupArbiter` (queue ``δ_i``,
  holders, ζ bits). A request from a console outside every group, or naming
  objects of another group, is denied with the reason. In an MM/SS group an
  auxiliary's request must come through the primary (METHOD §6). On a grant the
  console receives the latest measured states of all other groups' objects; every
  object is told which consoles may command it (:class:`Permission`).
* Leases. Any message from a holder renews its lease; a silent holder loses the
  permission when the lease ends, and the arm holds its last setpoint.
* State sets ``σ``. Predicted trajectories from consoles and measured samples from
  objects go into the object's :class:`StateSet`; measured ones replace predicted
  ones at the same stamps.
* Delays (Eqs. 13, 15). The node probes every console periodically; the echo gives
  ``T'_d`` (node -> console) and ``T'_u`` (console -> node). Consoles report their
  rows ``T_i`` (:class:`DelayRow`), which fill ``T_c``, ``T_u`` and ``T_d``.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from mmteleop.arbiter import ArbiterEvent, DecisionKind, GroupArbiter
from mmteleop.delays import DelayMatrix
from mmteleop.errors import ConfigError, ProtocolError
from mmteleop.estimators import DelayEstimator, RunningMax
from mmteleop.grouping import group
from mmteleop.messages import (
    BaseMessage,
    CommandSequence,
    DelayEcho,
    DelayProbe,
    DelayRow,
    Deny,
    DenyReason,
    Grant,
    GroupKind,
    GroupTable,
    OperationRequest,
    Permission,
    PredictedTrajectory,
    Queued,
    Release,
    Released,
    StateSample,
    SubtaskSchedule,
)
from mmteleop.parties import NODE_ID, Outgoing
from mmteleop.probes import DelayProber
from mmteleop.redundancy import check_copies, repeat
from mmteleop.server.stateset import StateSet

RELAY_MEMORY = 1024
"""Shared chunks (origin, sequence id) the node remembers having relayed."""

TABLE_REPEAT_S = 5.0
"""[s] with ``copies > 1`` the node re-sends the current group table this often."""


@dataclass(frozen=True)
class NodeConfig:
    """Settings of the mediation node."""

    lease_s: float = 10.0  # [s] permission lease from the holder's last message
    probe_period_s: float = 1.0  # [s] delay probes to every console
    arbitrate_mm_ss: bool = True  # False: MM/SS groups are arbitrated by their primary (§7)
    copies: int = 1  # critical messages are sent this many times (mmteleop.redundancy)

    def __post_init__(self) -> None:
        check_copies(self.copies)
        if not self.lease_s > 0 or not self.probe_period_s > 0:
            raise ConfigError(
                "lease_s and probe_period_s must be > 0, got "
                f"{self.lease_s!r}, {self.probe_period_s!r}"
            )


class MediationNode:
    """The active intermediate service node S."""

    def __init__(
        self,
        consoles: Sequence[str],
        objects: Sequence[str],
        schedule: SubtaskSchedule,
        config: NodeConfig | None = None,
        *,
        estimator: Callable[[], DelayEstimator] = RunningMax,
    ) -> None:
        self.id = NODE_ID
        self.consoles = tuple(consoles)
        self.objects = tuple(objects)
        self.schedule = schedule
        self.config = config or NodeConfig()
        self.delays = DelayMatrix(self.consoles, self.objects, NODE_ID, estimator=estimator)
        self.prober = DelayProber(NODE_ID, self.consoles, self.config.probe_period_s)
        self.sigma = {g: StateSet(g) for g in self.objects}
        self.table: GroupTable | None = None
        self.subtask: int | None = None
        self.arbiters: dict[str, GroupArbiter] = {}
        self._perm_serial = 0
        self._primary_arbitrated: set[str] = set()
        self._permitted: dict[str, list[str]] = {g: [] for g in self.objects}
        # window edges one after the other (a repeating schedule has no last one)
        self._next_boundary = schedule.next_boundary(-math.inf)
        self.log: list[tuple[float, str, str]] = []  # (t, event, detail) for tests and the log
        # Per sender and console, the newest request or release taken (by its send time
        # t_s): a copy or an overtaken one changes nothing (docs/method.md, "Real links").
        self._said: dict[tuple[str, str], OperationRequest | Release] = {}
        self.duplicates = 0
        self._next_table = math.inf  # with copies > 1 the table is re-sent (a lost one)
        self._relayed: OrderedDict[tuple[str, str], None] = OrderedDict()  # shared chunks

    # -- queries ------------------------------------------------------------
    def zeta(self) -> dict[str, dict[str, int]]:
        """The operating-state vector: ``o`` bit per console, ``v`` bit per object."""
        o = {c: 0 for c in self.consoles}
        v = {g: 0 for g in self.objects}
        for arb in self.arbiters.values():
            o.update({c: b for c, b in arb.o_bits.items() if b})
            v.update({g: b for g, b in arb.v_bits.items() if b})
        return {"o": o, "v": v}

    def queues(self) -> dict[str, list[str]]:
        """``δ_i`` per group: waiting consoles in arrival order."""
        return {gid: [r.console_id for r in a.queue] for gid, a in self.arbiters.items()}

    def next_timer(self) -> float:
        times = [self._next_boundary, self.prober.next_due_s, self._next_table]
        times += [t for a in self.arbiters.values() if (t := a.next_expiry()) is not None]
        return min(times)

    # -- timers ----------------------------------------------------------------
    def on_timer(self, now: float) -> list[Outgoing]:
        return repeat(self._on_timer(now), self.config.copies)

    def _on_timer(self, now: float) -> list[Outgoing]:
        out: list[Outgoing] = []
        if now >= self._next_boundary:
            # Edges passed while nothing ran (a resumed session, whose time went on
            # through the downtime; a looped one has edges without end) all switch at
            # ``now`` to the same window: one switch does it.
            while (after := self.schedule.next_boundary(self._next_boundary)) <= now:
                self._next_boundary = after
            out += self._switch(now)
        for arb in self.arbiters.values():
            end = arb.next_expiry()
            if end is not None and end <= now:
                out += self._apply(arb, arb.handle(ArbiterEvent.EXPIRE, now), now)
        if now >= self._next_table and self.table is not None:
            # Redundancy on: a console whose links were dark at the switch learns its
            # sub-task within TABLE_REPEAT_S of their return (a copy changes nothing).
            out += [(c, self.table) for c in self.consoles]
        if now >= self._next_table:
            self._next_table = now + TABLE_REPEAT_S
        for probe in self.prober.poll(now):
            msg = DelayProbe(
                sender=NODE_ID, receiver=probe.dst, probe_id=probe.probe_id, t_send=probe.t_send_s
            )
            out.append((probe.dst, msg))
        return out

    def _switch(self, now: float) -> list[Outgoing]:
        """Close the old groups and, if a window starts here, group its assignment."""
        out: list[Outgoing] = []
        for arb in self.arbiters.values():
            out += self._apply(arb, arb.handle(ArbiterEvent.CLOSE, now), now)
        self.arbiters = {}
        for obj in self._primary_arbitrated:
            self._permitted[obj] = ["?"]  # force a reset: the old primary's permission ends
        self._primary_arbitrated = set()
        i = self.schedule.index_at(now)
        if i is None:
            self.table, self.subtask = None, None
            self.log.append((now, "subtask", "none"))
        else:
            self.table = group(
                self.schedule.assignment(i), self.consoles, self.objects, subtask_index=i
            )
            self.subtask = i
            for g in self.table.groups:
                if g.group_kind is GroupKind.MM_SS and not self.config.arbitrate_mm_ss:
                    self._primary_arbitrated.update(g.objects)
                    continue
                self.arbiters[g.group_id] = GroupArbiter(g, self.config.lease_s)
            self.log.append((now, "subtask", f"{i}: {[gr.group_id for gr in self.table.groups]}"))
        out += [(c, self.table) for c in self.consoles if self.table is not None]
        if self.config.copies > 1:
            self._next_table = now + TABLE_REPEAT_S
        reset = self._primary_arbitrated
        self._primary_arbitrated = set()
        out += self._permissions(now)  # every permission ends at a switch, also §7 ones
        self._primary_arbitrated = reset
        self._next_boundary = self.schedule.next_boundary(self._next_boundary)
        return out

    # -- messages --------------------------------------------------------------
    def handle(self, msg: BaseMessage, src: str, now: float) -> list[Outgoing]:
        """One message from ``src`` at ``now``; returns what to send."""
        return repeat(self._handle(msg, src, now), self.config.copies)

    def _is_copy(self, msg: OperationRequest | Release, src: str) -> bool:
        """Whether ``msg`` is a copy of, or older than, the last request or release
        ``src`` sent for its console (copies come over the same link); else it
        becomes that."""
        key = (src, msg.console_id)
        last = self._said.get(key)
        if last is not None and (msg == last or msg.t_s < last.t_s):
            self.duplicates += 1
            return True
        self._said[key] = msg
        return False

    def _handle(self, msg: BaseMessage, src: str, now: float) -> list[Outgoing]:
        for arb in self.arbiters.values():
            arb.touch(src, now)
        if isinstance(msg, OperationRequest | Release) and self._is_copy(msg, src):
            return []
        if isinstance(msg, OperationRequest):
            return self._on_request(msg, src, now)
        if isinstance(msg, Release):
            return self._on_release(msg, src, now)
        if isinstance(msg, StateSample):
            if msg.object_id in self.sigma:
                self.sigma[msg.object_id].add_measured(msg)
                self.delays.observe(msg.object_id, NODE_ID, msg.t_m, now, now)
            return []
        if isinstance(msg, PredictedTrajectory):
            if msg.object_id in self.sigma:
                self.sigma[msg.object_id].add_predicted(msg)
            return []
        if isinstance(msg, DelayEcho):
            result = self.prober.on_echo(src, msg.probe_id, msg.t_recv, now, msg.t_reply)
            if result is not None:
                self.delays.observe_probe(result, now)
            return []
        if isinstance(msg, DelayProbe):
            return [(src, DelayEcho.answer(msg, t_recv=now, t_reply=now))]
        if isinstance(msg, DelayRow):
            self._on_row(msg, now)
            return []
        if isinstance(msg, CommandSequence):
            return self._relay_shared(msg, src)
        raise ProtocolError(f"node: unexpected {type(msg).__name__} from {src}")

    def _relay_shared(self, seq: CommandSequence, src: str) -> list[Outgoing]:
        """Shared intent routed via the node: pass it to the primary's group (§6)."""
        grp = self.table.group_of_console(src) if self.table else None
        if not seq.shared or grp is None or grp.primary != src or seq.origin != src:
            return []
        key = (src, seq.seq_id)
        if key in self._relayed:  # a copy: relayed once (each relay goes `copies` times)
            self.duplicates += 1
            return []
        self._relayed[key] = None
        if len(self._relayed) > RELAY_MEMORY:
            self._relayed.popitem(last=False)
        return [(c, seq) for c in grp.consoles if c != src]

    def _on_row(self, row: DelayRow, now: float) -> None:
        c = row.console_id
        for k, d in row.to_consoles.items():
            if k in self.consoles and k != c:
                self.delays.observe_delay(c, k, d, now)
        for g, d in row.to_objects.items():
            if g in self.objects:
                self.delays.observe_delay(c, g, d, now)
        for g, d in row.from_objects.items():
            if g in self.objects:
                self.delays.observe_delay(g, c, d, now)

    def _deny(
        self, req: OperationRequest, src: str, reason: DenyReason, detail: str, now: float
    ) -> list[Outgoing]:
        self.log.append((now, "deny", f"{req.console_id}: {reason.value}"))
        deny = Deny(
            console_id=req.console_id, group_id=req.group_id, reason=reason, detail=detail, t_s=now
        )
        return [(src, deny)]

    def _on_request(self, req: OperationRequest, src: str, now: float) -> list[Outgoing]:
        if self.table is None:
            return self._deny(req, src, DenyReason.NO_SUBTASK, "no sub-task is running", now)
        grp = self.table.group_of_console(req.console_id)
        if grp is None:
            detail = f"{req.console_id} is in no group of sub-task {self.subtask}"
            return self._deny(req, src, DenyReason.NOT_IN_GROUP, detail, now)
        foreign = sorted(set(req.object_ids) - set(grp.objects))
        if grp.group_id != req.group_id or foreign:
            detail = (
                f"{req.console_id} is in group {grp.group_id} with objects {grp.objects}; "
                f"asked for group {req.group_id} objects {req.object_ids}"
            )
            return self._deny(req, src, DenyReason.OBJECTS_NOT_IN_GROUP, detail, now)
        if src != req.console_id and src != grp.primary:
            detail = f"{src} may not request for {req.console_id}"
            return self._deny(req, src, DenyReason.NOT_IN_GROUP, detail, now)
        if grp.group_kind is GroupKind.MM_SS and src != grp.primary:
            detail = f"in MM/SS group {grp.group_id} requests go through the primary {grp.primary}"
            return self._deny(req, src, DenyReason.NOT_PRIMARY, detail, now)
        arb = self.arbiters.get(grp.group_id)
        if arb is None:
            detail = f"group {grp.group_id} is arbitrated by its primary {grp.primary}"
            return self._deny(req, src, DenyReason.NOT_PRIMARY, detail, now)
        return self._apply(arb, arb.handle(ArbiterEvent.REQUEST, now, request=req), now, via=src)

    def _on_release(self, rel: Release, src: str, now: float) -> list[Outgoing]:
        arb = self.arbiters.get(rel.group_id)
        if arb is None or rel.console_id not in arb.holders:
            return []  # nothing held: a late or duplicate release changes nothing
        if src != rel.console_id and src != arb.group.primary:
            return []
        return self._apply(arb, arb.handle(ArbiterEvent.RELEASE, now, console=rel.console_id), now)

    def _apply(
        self, arb: GroupArbiter, decisions: list, now: float, via: str | None = None
    ) -> list[Outgoing]:
        out: list[Outgoing] = []
        gid = arb.group.group_id
        primary = arb.group.primary
        for d in decisions:
            # Answers to an auxiliary travel back through the primary (§6).
            dst = primary if (arb.shared and d.console != primary and primary) else d.console
            if d.kind is DecisionKind.GRANT:
                states = [
                    s.latest
                    for g, s in self.sigma.items()
                    if g not in arb.group.objects and s.latest is not None
                ]
                msg: BaseMessage = Grant(
                    console_id=d.console,
                    group_id=gid,
                    object_ids=list(arb.group.objects),
                    t_s=now,
                    lease_s=arb.lease_s,
                    states=states,
                )
                self.log.append((now, "grant", f"{d.console} {gid}"))
            elif d.kind is DecisionKind.QUEUED:
                msg = Queued(console_id=d.console, group_id=gid, position=d.position, t_s=now)
            elif d.kind is DecisionKind.RELEASED:
                assert d.reason is not None
                msg = Released(console_id=d.console, group_id=gid, reason=d.reason, t_s=now)
                self.log.append((now, "released", f"{d.console} {gid} {d.reason.value}"))
            else:
                msg = Deny(
                    console_id=d.console,
                    group_id=gid,
                    reason=DenyReason.NO_SUBTASK,
                    detail="the sub-task ended before the request was served",
                    t_s=now,
                )
            out.append((dst, msg))
        return out + self._permissions(now)

    def _permissions(self, now: float) -> list[Outgoing]:
        """Tell every object whose permitted consoles changed."""
        want: dict[str, list[str]] = {g: [] for g in self.objects}
        for arb in self.arbiters.values():
            for g in arb.group.objects:
                want[g] = arb.permitted()
        out: list[Outgoing] = []
        for g, consoles in want.items():
            if g in self._primary_arbitrated and consoles == []:
                continue  # the group's primary issues this object's permissions (§7)
            if consoles != self._permitted[g]:
                self._permitted[g] = consoles
                self._perm_serial += 1
                perm = Permission(object_id=g, consoles=consoles, t_s=now, serial=self._perm_serial)
                out.append((g, perm))
        return out
