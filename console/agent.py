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
* Planning. While it may command, the console samples its operator's intent
  (a :mod:`behaviour <console.behaviours>`) on the 50 ms grid, rate-limited inside
  the velocity limits, and sends chunks of setpoints whose ``t_e`` follow Eq. 12 / 23
  (primary: ``t_plan + tau_T``; auxiliary: ``t_plan + dt_p + tau_T``). A new
  ``seq_id`` starts at every sequence start of the schedule.
* Fusion (primary, Eq. 24). The primary keeps its own and the auxiliaries'
  setpoints per tick; a tick is sent as soon as every recently active auxiliary
  has contributed, or at its deadline ``t_e - tau_u - margin``. The fused chunk
  goes to the object and, as shared intent, to the other group consoles.
  Auxiliary setpoints for a tick already sent are counted late.
* Prediction. A :class:`FastPredictor` per group object knows the console's own
  setpoints and replaces them with the fused ones as they arrive; it re-anchors on
  every measured state. A shadow predictor that knows only the console's own
  setpoints gives the no-sharing baseline; the last measured state is the naive
  baseline. Sharing consoles send their predicted trajectory to the node (σ).
* A console that does not use the shared method (Type 2, METHOD §8) sends its
  own setpoints straight to the arm, shares nothing and fuses nothing, but still
  takes the fused setpoints it receives into its prediction.
* Delays. The console probes the other consoles and the objects, measures the
  downlink passively from every state sample, and reports its row ``T_i``.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from console.behaviours import Behaviour
from console.fusion import fuse
from console.planning import (
    PlanState,
    _command,
    forget_ticks,
    measurement_of,
    predictor_pair,
    rejected_ticks,
    track_many,
)
from console.roles import Role, assign_roles, assign_roles_system
from mmteleop.errors import ConfigError, MMTeleopError, ProtocolError
from mmteleop.messages import (
    BaseMessage,
    Command,
    CommandSequence,
    DelayEcho,
    DelayProbe,
    DelayRow,
    Deny,
    DenyReason,
    ExecutionReport,
    Grant,
    Group,
    GroupKind,
    GroupRoles,
    GroupTable,
    OperationRequest,
    Permission,
    PredictedTrajectory,
    Queued,
    Rejection,
    Release,
    Released,
    ReleaseReason,
    StateSample,
)
from robot_model.model import FloatArray
from robot_model.plant import PlantConfig
from robot_model.predictor import FastPredictor
from server.arbiter import ArbiterEvent, DecisionKind, GroupArbiter
from server.delays import DelayEstimator, DelayMatrix, DelayProber, RunningMax

Outgoing = tuple[str, BaseMessage]
NODE_ID = "S"


@dataclass(frozen=True)
class ConsoleConfig:
    """Settings of one console."""

    uses_method: bool = True  # False: Type 2 (no sharing, no fusion)
    k_p: float | None = None  # None: automatic (Eq. 22 upper bound; 1.2 in SM groups)
    command_period_s: float = 0.05
    chunk_s: float = 1.0  # setpoints are sent in chunks of this length
    primary_processing_s: float = 0.01  # dt_p of Eq. 23
    probe_period_s: float = 1.0
    row_period_s: float = 2.0
    predict_step_s: float = 2.0  # sampling of the trajectory sent to the node
    share_prediction_s: float = 10.0  # how often the predicted trajectory goes to the node
    passive_delay_s: float = 0.5  # downlink delay measured from a state sample this often
    send_margin_s: float = 0.5  # the primary sends a tick this long before its deadline
    active_aux_s: float = 2.0  # an auxiliary counts as active this long after its last chunk
    share_route: str = "direct"  # "direct" (console -> console) or "node" (via S)
    arbiter: str = "node"  # "primary": in MM/SS groups the primary arbitrates (§7)
    lease_s: float = 10.0  # [s] leases the primary grants in "primary" mode

    def __post_init__(self) -> None:
        if self.arbiter not in ("node", "primary"):
            raise ConfigError(f"arbiter must be 'node' or 'primary', got {self.arbiter!r}")
        if self.k_p is not None and not self.k_p > 1.0:
            raise ConfigError(f"k_p must be > 1 (Eq. 22) or None for automatic, got {self.k_p!r}")
        if self.share_route not in ("direct", "node"):
            raise ConfigError(f"share_route must be 'direct' or 'node', got {self.share_route!r}")


SM_K_P = 1.5  # automatic k_p of single-console groups (Eq. 12 margin over the uplink)
ROLES_PERIOD_S = 1.0  # [s] the primary re-evaluates roles and tau_T (Eqs. 20-22)
REQUEST_POLL_S = 0.5  # [s] how often a console without permission checks whether to ask
REST_LOOKAHEAD_S = 5.0  # [s] an SM operator is "at rest" if its intent holds this long
REST_TOL_RAD = 1e-4  # [rad] and stays this close to the arm's goal
REQUEST_RETRY_S = 10.0  # [s] ask again if no answer came (answers may take a loop delay)


class ConsoleAgent:
    """Operator station ``c_i`` (sans-IO)."""

    def __init__(
        self,
        console_id: str,
        consoles: Sequence[str],
        objects: Mapping[str, PlantConfig],
        behaviour: Behaviour | Mapping[str, Behaviour],
        *,
        config: ConsoleConfig | None = None,
        weights: Mapping[str, float] | None = None,
        sequence_starts: Sequence[float] = (0.0,),
        estimator: Callable[[], DelayEstimator] = RunningMax,
        node_id: str = NODE_ID,
    ) -> None:
        self.id = console_id
        self.consoles = tuple(consoles)
        self.objects = dict(objects)
        # One operator intent per object (arms differ in home pose and limits).
        self.behaviours: dict[str, Behaviour] = (
            dict(behaviour)
            if isinstance(behaviour, Mapping)
            else dict.fromkeys(self.objects, behaviour)
        )
        self.config = cfg = config or ConsoleConfig()
        self.weights = dict(weights or {c: 1.0 for c in self.consoles})
        self.node_id = node_id
        self.delays = DelayMatrix(self.consoles, list(self.objects), node_id, estimator=estimator)
        peers = [c for c in self.consoles if c != console_id] + list(self.objects)
        self.prober = DelayProber(console_id, peers, cfg.probe_period_s)
        self._seq_starts = sorted(sequence_starts)
        self.table: GroupTable | None = None
        self.group: Group | None = None
        self.roles: GroupRoles | None = None
        self.holding = False
        self._requested_at: float | None = None
        self.pred: dict[str, FastPredictor] = {}
        self.shadow: dict[str, FastPredictor] = {}
        self.latest: dict[str, StateSample] = {}
        self.counts: Counter[str] = Counter()
        self.aux_late: Counter[str] = Counter()  # primary: late auxiliary setpoints by origin
        self.arrivals: list[tuple[str, float, FloatArray]] = []  # (object, t_m, predicted q)
        # Keep arrivals only for samples taken on this grid [s] (None: every sample);
        # a scorer that reads a coarser grid spares the predictions it would drop.
        self.arrival_grid_s: float | None = None
        self.last_answer: BaseMessage | None = None  # latest grant/deny/queued/released
        self._plans: dict[str, PlanState] = {}
        self._stable: dict[str, tuple[str, int]] = {}  # object -> last command stamped t'_E
        self._last_sent: dict[str, tuple[str, int]] = {}  # object -> last command sent
        self.releases = 0
        self.arbiter: GroupArbiter | None = None  # §7 system mode, when primary
        self._perm_serial = 0
        self._seq_tick: dict[tuple[str, int], int] = {}
        self._own: dict[int, FloatArray] = {}
        self._aux: dict[str, dict[int, FloatArray]] = defaultdict(dict)
        self._aux_seen: dict[str, float] = {}
        self._joined: set[str] = set()
        self._sent_tick: int | None = None
        self._fused_no = 0
        self._fq: FloatArray | None = None  # last fused setpoint sent, and its rate
        self._fv: FloatArray | None = None
        self._fq_tick = -1
        self._next_wake = 0.0
        self._next_row = 0.0
        self._last_roles_sent = -math.inf
        self._next_roles = 0.0
        self._next_share = 0.0
        self._next_passive: dict[str, float] = {}

    # -- queries for the runtime, the metrics and the viewer ----------------------
    @property
    def role(self) -> Role:
        """This console's role in its group now."""
        g = self.group
        if g is None:
            return Role.MONITOR
        if g.group_kind is not GroupKind.MM_SS or g.primary == self.id:
            return Role.PRIMARY
        if self.roles is None:
            return Role.OBSERVER  # no announcement yet: may not command
        return Role.AUXILIARY if self.roles.roles.get(self.id) == "auxiliary" else Role.OBSERVER

    @property
    def object_id(self) -> str | None:
        """The object this console predicts and commands (its group's first)."""
        return self.group.objects[0] if self.group else None

    def predicted_now(self, t: float, shadow: bool = False) -> FloatArray | None:
        """Predicted-now joint angles of the group's object (None before any sample)."""
        obj = self.object_id
        table = self.shadow if shadow else self.pred
        if obj is None or obj not in table or table[obj].last_measurement is None:
            return None
        if t < table[obj].last_measurement.t_m:  # type: ignore[union-attr]
            return None
        return table[obj].state_at(t)[0]

    def tau_T(self, obj: str | None = None) -> float | None:
        """The delay threshold this console uses now [s] (None: not known yet)."""
        g = self.group
        obj = obj or self.object_id
        if g is None or obj is None:
            return None
        if g.group_kind is GroupKind.MM_SS and self.config.uses_method:
            return self.roles.tau_T_s if self.roles else None  # the primary's (Eqs. 21, 23)
        # Single-console group, or a Type 2 console using its own uplink (Eq. 12).
        tau_u = self.delays.get(self.id, obj)
        return None if tau_u is None else (self.config.k_p or SM_K_P) * tau_u

    def next_timer(self) -> float:
        return self._next_wake

    # -- messages --------------------------------------------------------------------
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
            if self.group is not None and msg.group_id == self.group.group_id:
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
        self.table = table
        self.group = table.group_of_console(self.id)
        self.roles = None
        self.holding = False
        self._requested_at = None
        self._plans.clear()
        self._own.clear()
        self._aux.clear()
        self._joined.clear()
        self._sent_tick = None
        self._fq = None
        for p in [*self.pred.values(), *self.shadow.values()]:
            # A new sub-task resets every permission: nothing queued will execute.
            p.clear_after(now)
        self.arbiter = None
        if self._system_mode():
            assert self.group is not None
            self.arbiter = GroupArbiter(self.group, self.config.lease_s)
            self._perm_serial = 0
        for obj in self.group.objects if self.group else ():
            if obj not in self.pred:
                self.pred[obj], self.shadow[obj] = predictor_pair(
                    self.objects[obj], self.latest.get(obj)
                )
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
            self.holding = False
            self._requested_at = None
            self._plans.clear()
            for p in [*self.pred.values(), *self.shadow.values()]:
                p.clear_after(now)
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
        if s.object_id in self.pred:
            p = self.pred[s.object_id]
            if (
                record
                and p.last_measurement is not None
                and s.t_m > p.last_measurement.t_m
                and self._on_arrival_grid(s.t_m)
            ):
                self.arrivals.append((s.object_id, s.t_m, p.state_at(s.t_m)[0]))
            m = measurement_of(s)
            p.update(m)
            self.shadow[s.object_id].update(m)  # both anchor lazily, when next asked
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
        if seq.shared and g.primary != self.id:
            # Shared intent from the primary: it replaces this console's own guesses.
            p = self.pred.get(seq.object_id)
            if p is not None:
                period = self.config.command_period_s
                p.replace_setpoints(
                    (("own", round(c.t_e / period)), ("fused", round(c.t_e / period)), c.t_e, c.q)
                    for c in seq.commands
                )
            return []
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

    def _on_rejection(self, rej: Rejection, now: float) -> list[Outgoing]:
        self.counts["rejected"] += 1
        if rej.reason.value == "late":
            self.counts["late"] += 1
            est = self.delays.get(self.id, rej.rejected_by)
            if est is not None and rej.late_by_s is not None:
                # A late arrival is an uplink delay sample the probes missed: it raises
                # the estimate (and so tau_T) like a probe would (Eq. 13/16).
                self.delays.observe_delay(self.id, rej.rejected_by, est + rej.late_by_s, now)
        if rej.reason.value in ("too_fast", "late"):
            # Re-plan the next chunk (own and fused) from the re-anchored prediction.
            for ps in self._plans.values():
                ps.last_q = None
            self._fq = None
        obj = rej.rejected_by if rej.rejected_by in self.pred else self.object_id
        if rej.seq_id is not None and obj in self.pred:
            ticks = rejected_ticks(self._seq_tick, rej.seq_id, rej.index)
            forget_ticks((self.pred[obj], self.shadow[obj]), ticks)
        return []

    # -- timer -------------------------------------------------------------------------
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

    def _send_margin(self, tau_u: float) -> float:
        """How long before a tick's deadline the primary sends it: the configured margin,
        but never more than half the slack ``tau_T - tau_u`` (short delays), so the
        primary's own plan for a tick always exists before the tick is sent."""
        tau_T = self.roles.tau_T_s if self.roles is not None else tau_u
        return max(0.0, min(self.config.send_margin_s, 0.5 * (tau_T - tau_u)))

    def _is_primary_mm(self) -> bool:
        g = self.group
        return g is not None and g.group_kind is GroupKind.MM_SS and g.primary == self.id

    def _fuses(self) -> bool:
        return self._is_primary_mm() and self.config.uses_method and self.holding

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
                    if tau_T is None or ps is None or ps.next_tick is None:
                        times.append(now + period)
                    else:
                        times.append(ps.next_tick * period - self._lead(tau_T))
            pending = [min(d) for d in (self._own, *self._aux.values()) if d]
            if self._fuses() and pending and self.object_id is not None:
                tau_u = self.delays.get(self.id, self.object_id) or 0.0
                times.append(min(pending) * period - tau_u - self._send_margin(tau_u))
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
        assign = assign_roles_system if self.arbiter is not None else assign_roles  # Eq. 27
        try:
            ra = assign(self.id, g.consoles, tau_p, tau_pu, k_p)
        except MMTeleopError:
            ra = assign_roles(
                self.id, g.consoles, tau_p, tau_pu, 1.0 + max(tau_p.values()) / tau_pu
            )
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

    def _starts_new_sequence(self, t_from: float, t_to: float) -> bool:
        return any(t_from < s <= t_to for s in self._seq_starts)

    def _commanded(self) -> tuple[str, ...]:
        """Objects this console plans for: all of an SM/MS group, the one of an MM/SS."""
        g = self.group
        if g is None:
            return ()
        return tuple(g.objects) if g.group_kind is not GroupKind.MM_SS else tuple(g.objects[:1])

    def _lead(self, tau_T: float) -> float:
        sharing_aux = self.role is Role.AUXILIARY and self.config.uses_method
        return tau_T + (self.config.primary_processing_s if sharing_aux else 0.0)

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
        if tau_T is None or obj not in self.pred:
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
        # Tick k is planned to be sent at t_plan(k) = k * period - lead (Eqs. 12, 23).
        first_due = math.ceil((now + lead) / period - 1e-9)
        if ps.next_tick is None or ps.next_tick * period - lead < now - period - 1e-9:
            ps.next_tick = first_due
            ps.last_q = None
        k0 = ps.next_tick
        if k0 * period - lead > now + 1e-9:
            return []  # the next chunk's planned send time has not come
        k1 = math.floor((now + cfg.chunk_s + lead) / period + 1e-9)
        if ps.last_q is None or self._starts_new_sequence((k0 - 1) * period - lead, now):
            ps.seq_no += 1
            ps.seq_index = 0
        p = self.pred[obj]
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
        keys: list[Hashable] = [("own", k) for k in tick_list]
        t_es = ks * period
        p.add_setpoint_array(keys, t_es, qs)
        self.shadow[obj].add_setpoint_array(keys, t_es, qs)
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
                _command(first_index + i, q, k * period, now)
                for i, (k, q) in enumerate(zip(tick_list, qs, strict=True))
            ]
            seq = CommandSequence(
                seq_id=seq_id, origin=self.id, object_id=obj, commands=cmds, shared=False
            )
            if g is None or g.group_kind is not GroupKind.MM_SS or not cfg.uses_method:
                out.append((obj, seq))  # SM group or Type 2: straight to the arm
            elif g.primary is not None:
                out.append((g.primary, seq))  # Eq. 23: auxiliary commands go to the primary
        if cfg.uses_method and now >= self._next_share:
            self._next_share = now + cfg.share_prediction_s
            out += self._share_prediction(obj, seq_id, now, tick_list[-1] * period)
        return out

    def _share_prediction(self, obj: str, seq_id: str, now: float, t_last: float) -> list[Outgoing]:
        p = self.pred[obj]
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

    def _fuse_and_send(self, now: float) -> list[Outgoing]:
        obj = self.object_id
        g = self.group
        if obj is None or g is None or not (self._own or any(self._aux.values())):
            return []
        cfg = self.config
        period = cfg.command_period_s
        tau_u = self.delays.get(self.id, obj) or 0.0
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
        margin = self._send_margin(tau_u)
        for k in sorted(wanted):
            complete = k in self._own and all(k in self._aux[c] for c in active)
            if complete or now >= k * period - tau_u - margin:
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
        p = self.pred[obj]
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
            fused.append(_command(i, fq[i], k * period, now))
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
        p.replace_setpoints(
            (("own", round(c.t_e / period)), ("fused", round(c.t_e / period)), c.t_e, c.q)
            for c in fused
        )
        out: list[Outgoing] = [(obj, seq)]
        others = [c for c in g.consoles if c != self.id]
        if cfg.share_route == "node":
            out.append((self.node_id, seq))
        else:
            out += [(c, seq) for c in others]
        return out
