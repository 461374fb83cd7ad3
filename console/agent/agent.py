"""A console's operator logic ``c_i``: a sans-IO protocol party (docs/architecture.md).

The agent takes messages and timer calls with ``now`` and returns what to send. It
is a composition of small parts, each with its own state:

* :class:`~mmteleop.console.agent.group_view.GroupView`: the group table, the console's group and
  role, the primary's role announcement;
* :class:`~mmteleop.console.agent.delay_upkeep.DelayUpkeep`: probes, passive downlink samples, the
  delay matrix, its row report and the bounds drawn from it;
* :class:`~mmteleop.console.agent.timing.Timing`: ``tau_T``, the lead and the reach (Eqs. 12, 23);
* :class:`~mmteleop.console.agent.permission.Permission`: the permission life cycle (a table);
* :class:`~mmteleop.console.agent.planner.Planner`: chunks of setpoints from the operator's
  :class:`~mmteleop.console.agent.intent.IntentSource`;
* :class:`~mmteleop.console.agent.fusion_stream.FusionStream` and
  :class:`~mmteleop.console.agent.primary.PrimaryDuties`: what a primary does for its group;
* :class:`~mmteleop.console.agent.feedback.Feedback`: state samples, shared commands, refusals
  and stability reports coming back;
* :class:`~mmteleop.console.agent.book.CommandBook`: what each object is expected to run, and the
  predictors of the ghost.

The agent routes messages between them and keeps the order of what they send. The
parts read one :class:`~mmteleop.console.agent.context.PartContext` and never call each other: what
one part learns that another must act on it returns (``Planned``, ``ReAnchor``,
``Stamped``), and the agent dispatches it. The UI reads the agent through read-only
accessors (``latest``, ``counts``, ``predicted_of``, ``basis_of``, ``trail_of``);
see docs/architecture.md, "From a person's intent to the ghost".
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from types import MappingProxyType

from mmteleop.arbiter import ArbiterEvent
from mmteleop.checks import FloatArray
from mmteleop.console.agent.book import Basis, CommandBook
from mmteleop.console.agent.context import PartContext
from mmteleop.console.agent.counts import AgentCounts
from mmteleop.console.agent.delay_upkeep import DelayUpkeep
from mmteleop.console.agent.feedback import Feedback
from mmteleop.console.agent.fusion_stream import FusionStream
from mmteleop.console.agent.group_view import GroupView
from mmteleop.console.agent.intent import IntentSource, ScriptedIntent
from mmteleop.console.agent.permission import PermEvent, Permission, PermState
from mmteleop.console.agent.planner import Planner
from mmteleop.console.agent.primary import PrimaryDuties
from mmteleop.console.agent.sent_log import SentLog
from mmteleop.console.agent.settings import REQUEST_POLL_S, AgentSettings
from mmteleop.console.agent.timing import Timing
from mmteleop.console.operators.behaviours import Behaviour
from mmteleop.delays import DelayView
from mmteleop.errors import MMTeleopError
from mmteleop.estimators import DelayEstimator, RunningMax
from mmteleop.messages import (
    BaseMessage,
    CommandSequence,
    DelayEcho,
    DelayProbe,
    Deny,
    ExecutionReport,
    Grant,
    Group,
    GroupRole,
    GroupRoles,
    GroupTable,
    OperationRequest,
    Queued,
    Rejection,
    Release,
    Released,
    ReleaseReason,
    StateSample,
)
from mmteleop.parties import NODE_ID, Outgoing
from mmteleop.redundancy import repeat
from mmteleop.robot_model.plant import PlantConfig
from mmteleop.robot_model.reference import Prediction

__all__ = ["ConsoleAgent"]

WAKE_MIN_S = 1e-6  # [s] a timer due now runs this much later (never twice at one time)


class ConsoleAgent:
    """Operator station ``c_i`` (sans-IO): messages and timers over the parts it joins."""

    def __init__(
        self,
        console_id: str,
        consoles: Sequence[str],
        objects: Mapping[str, PlantConfig],
        intent: IntentSource | Behaviour | Mapping[str, Behaviour],
        *,
        settings: AgentSettings | None = None,
        weights: Mapping[str, float] | None = None,
        sequence_starts: Sequence[float] = (0.0,),
        sequence_period_s: float | None = None,
        estimator: Callable[[], DelayEstimator] = RunningMax,
        node_id: str = NODE_ID,
    ) -> None:
        self.id = console_id
        self.consoles = tuple(consoles)
        self.objects = dict(objects)
        self.node_id = node_id
        self.settings = cfg = settings or AgentSettings()
        self.weights = dict(weights or {c: 1.0 for c in self.consoles})
        if isinstance(intent, IntentSource):
            self.intent: IntentSource = intent
        elif isinstance(intent, Mapping):
            self.intent = ScriptedIntent(intent)
        else:
            self.intent = ScriptedIntent(dict.fromkeys(self.objects, intent))
        self.last_answer: BaseMessage | None = None  # latest grant/deny/queued/released
        self.duplicates: Counter[str] = Counter()  # copies ignored, by kind
        self._table_resend = False  # a reconnect: the next copy of the table is news
        self._heard_node = -math.inf  # [s] when a message of the node last arrived
        self.dark_releases = 0  # permissions given back because the node fell silent
        self.releases = 0
        self.view = GroupView(console_id)
        self.links = DelayUpkeep(
            console_id, self.consoles, list(self.objects), node_id, cfg, estimator
        )
        self.timing = Timing(self.view, self.links, cfg)
        self.permission = Permission()
        # What each object is expected to run (own plan, shared intent) and its predictors.
        self.book = CommandBook(console_id, cfg.command_period_s, journal=cfg.journal)
        self.sent = SentLog()
        ctx = PartContext(
            me=console_id, node_id=node_id, settings=cfg, view=self.view, links=self.links,
            timing=self.timing, book=self.book, sent=self.sent,
        )  # fmt: skip
        self.fusion = FusionStream(ctx, self.weights)
        self.primary = PrimaryDuties(ctx)
        self.planner = Planner(ctx, self.intent, sequence_starts, sequence_period_s)
        self.feedback = Feedback(ctx, self.objects)
        self.arrivals = self.feedback.arrivals  # (object, t_m, predicted q), for scoring
        self._next_wake = 0.0

    # -- what others read -------------------------------------------------------------
    @property
    def latest(self) -> Mapping[str, StateSample]:
        """The newest sample of every object (read-only)."""
        return self.feedback.latest

    @property
    def counts(self) -> AgentCounts:
        """What the parts counted so far (a snapshot; each part owns its counters)."""
        return AgentCounts.of(self.planner.counts, self.fusion.counts, self.feedback.counts)

    @property
    def table(self) -> GroupTable | None:
        return self.view.table

    @property
    def group(self) -> Group | None:
        return self.view.group

    @property
    def roles(self) -> GroupRoles | None:
        return self.view.roles

    @property
    def role(self) -> GroupRole:
        """This console's role in its group now."""
        return self.view.role

    @property
    def object_id(self) -> str | None:
        """The object this console predicts and commands (its group's first)."""
        return self.view.object_id

    def commanded(self) -> tuple[str, ...]:
        """The objects this console plans for (all of an SM/MS group, one of an MM/SS)."""
        return self.view.commanded()

    @property
    def arrival_grid_s(self) -> float | None:
        """Keep arrivals only for samples on this grid [s] (``None``: every sample)."""
        return self.feedback.arrival_grid_s

    @arrival_grid_s.setter
    def arrival_grid_s(self, grid: float | None) -> None:
        self.feedback.arrival_grid_s = grid

    @property
    def holding(self) -> bool:
        """Whether this console holds its group's permission."""
        return self.permission.holding

    @property
    def relaying(self) -> bool:
        """Whether this console (an MM/SS primary whose operator has not asked) holds its
        group's permission only for its auxiliaries."""
        return self.permission.relaying

    @property
    def delays(self) -> DelayView:
        """This console's delay estimates, read-only (its links upkeep owns the matrix)."""
        return self.links.matrix

    @property
    def aux_late(self) -> Mapping[str, int]:
        """Primary: late auxiliary setpoints by origin (read-only)."""
        return MappingProxyType(self.fusion.counts.late)

    def tau_T(self, obj: str | None = None) -> float | None:
        """The delay threshold this console uses now [s] (``None``: not known yet)."""
        return self.timing.tau_T(obj)

    def predicted_now(self, t: float, shadow: bool = False) -> FloatArray | None:
        """Predicted-now joint angles of the group's object (None before any sample)."""
        obj = self.object_id
        if obj is None or obj not in self.book:
            return None
        p = self.book.shadow(obj) if shadow else self.book.predictor(obj)
        m = p.last_measurement
        if m is None or t < m.t_m:
            return None
        return p.state_at(t)[0]

    def predicted_of(self, obj: str, t: float) -> FloatArray | None:
        """Predicted joint angles of any tracked ``obj`` at ``t`` (at or after its last
        sample; ``None``: not tracked, or never measured)."""
        if obj not in self.book:
            return None
        p = self.book.predictor(obj)
        return None if p.last_measurement is None else p.state_at(t)[0]

    def basis_of(self, obj: str, now: float) -> Basis:
        """What the prediction of another object (not the group's first) rests on."""
        return self.book.basis(obj, now, sole=True)

    def trail_of(self, obj: str, now: float, max_s: float, step_s: float) -> Prediction | None:
        """The predicted path of ``obj`` from now through its last known setpoint (plus a
        second, at most ``max_s``), every ``step_s`` (``None``: nothing ahead)."""
        if obj not in self.book:
            return None
        p = self.book.predictor(obj)
        last, m = p.last_setpoint_time(), p.last_measurement
        if m is None or last is None or last <= now:
            return None
        t0 = max(now, m.t_m)
        return p.trajectory(t0, min(last + 1.0, t0 + max_s), step_s)

    def basis(self, now: float) -> Basis:
        """What the predicted-now ghost of the group's object rests on at ``now``."""
        return self.book.basis(self.object_id, now, sole=self.view.sole_commander)

    def next_timer(self) -> float:
        return self._next_wake

    # -- the operator's acts ----------------------------------------------------------
    def ask(self, now: float) -> list[Outgoing]:
        """Ask for permission now (any back-off ends); a monitor asks the node anyway,
        which answers why not."""
        return repeat(self._ask(now), self.settings.copies)

    def _ask(self, now: float) -> list[Outgoing]:
        self.permission.handle(PermEvent.RETRY, now)
        self._next_wake = min(self._next_wake, now)
        if self.group is None:
            if self.table is None or not self.objects:
                return []
            obj = next(iter(self.objects))
            grp = self.table.group_of_object(obj)
            gid = grp.group_id if grp is not None else self.table.groups[0].group_id
            req = OperationRequest(console_id=self.id, group_id=gid, object_ids=[obj], t_s=now)
            return [(self.node_id, req)]
        return self._request(now)

    def release(self, now: float) -> list[Outgoing]:
        """Give the permission back (or withdraw the request): nothing of this console
        runs after ``tau_T`` from now. The primary of an MM/SS group whose auxiliaries
        asked keeps the group's permission for them (it relays, docs/method.md)."""
        return repeat(self._release(now), self.settings.copies)

    def _release(self, now: float) -> list[Outgoing]:
        g = self.group
        if g is None or not (self.permission.holding or self.permission.pending):
            return []
        leaves = self.permission.state in (PermState.HOLDING, PermState.ASKED)
        if leaves and self.view.leads_mm and self.primary.members_asked:
            self.permission.handle(PermEvent.LEAVE, now)
            self.planner.clear()
            self.fusion.drop_own()
            self.book.clear_from(now, now, own_only=True)  # the fused ticks sent still run
            return []
        self.permission.handle(PermEvent.RELEASE, now)
        self.planner.clear()
        self.book.clear_from(now + (self.tau_T() or 0.0), now)
        return [(self.node_id, Release(console_id=self.id, group_id=g.group_id, t_s=now))]

    def wake(self, now: float) -> None:
        """Run the timer at ``now`` (the operator's intent changed)."""
        self._next_wake = min(self._next_wake, now)

    # -- messages ---------------------------------------------------------------------
    def expect_table_resend(self) -> None:
        """The connection was re-made: the table the server re-sends is news (the node
        revoked what this console held), not a duplicate."""
        self._table_resend = True

    def handle(self, msg: BaseMessage, src: str, now: float) -> list[Outgoing]:
        return repeat(self._handle(msg, src, now), self.settings.copies)

    def _handle(self, msg: BaseMessage, src: str, now: float) -> list[Outgoing]:
        if src == self.node_id:
            self._heard_node = now
        self.primary.heard(src, now)
        if self.primary.arbitrates and isinstance(msg, Release) and msg.console_id == src:
            return self._arbitrate(ArbiterEvent.RELEASE, now, console=src)
        if isinstance(msg, StateSample):
            self.feedback.on_sample(msg, now)
            return []
        if isinstance(msg, CommandSequence):
            return self._on_commands(msg, src, now)
        if isinstance(msg, DelayProbe):
            return [self.links.on_probe(msg, src, now)]
        if isinstance(msg, DelayEcho):
            self.links.on_echo(msg, src, now)
            return []
        if isinstance(msg, GroupTable):
            if msg == self.table and not self._table_resend:
                self.duplicates["group_table"] += 1  # a copy: it must change nothing
                return []
            self._table_resend = False
            self._on_table(msg, now)
            return []
        if isinstance(msg, GroupRoles):
            self.view.take_roles(msg, src)
            return []
        if isinstance(msg, Grant | Queued | Deny | Released):
            return self._on_answer(msg, now)
        if isinstance(msg, OperationRequest):
            out = self._ask_for_group(msg, src, now)
            return out + self._route(self.primary.forward_request(msg, src, now), now)
        if isinstance(msg, Rejection):
            if self.feedback.on_rejection(msg, now) is not None:  # ReAnchor
                # Re-plan the next chunk (own and fused) from the re-anchored prediction.
                self.planner.re_anchor()
                self.fusion.re_anchor()
            return []
        if isinstance(msg, ExecutionReport):
            stamped = self.feedback.on_report(msg, now)
            if stamped is not None:
                self.planner.stamp_stable(stamped.object_id, stamped.seq_id, stamped.index)
            return []
        raise MMTeleopError(f"console {self.id}: unexpected {type(msg).__name__} from {src}")

    def _on_table(self, table: GroupTable, now: float) -> None:
        resent = self.view.take_table(table)
        self.permission.handle(PermEvent.TABLE, now)
        self.planner.clear()
        self.fusion.reset()
        if not resent:
            # A new sub-task resets every permission: nothing queued for it will run.
            # (Nobody plans past its window's end, so nothing of the old one is lost.)
            self.book.clear_from(table.t_start, now)
        self.primary.take_table()
        for obj in self.group.objects if self.group else ():
            self.book.track(obj, self.objects[obj], self.latest.get(obj))

    def _on_answer(self, msg: Grant | Queued | Deny | Released, now: float) -> list[Outgoing]:
        table, g = self.table, self.group
        switch = isinstance(msg, Released) and msg.reason is ReleaseReason.SUBTASK_SWITCH
        if (
            table is None
            or msg.t_s < table.t_start
            or (switch and msg.t_s <= table.t_start)
            or (g is not None and msg.group_id != g.group_id)
        ):
            return []  # an answer about an earlier sub-task, relayed late
        if msg.console_id != self.id:  # the primary relays answers to its auxiliaries
            return [(msg.console_id, msg)]
        last = self.last_answer
        if last is not None and (msg == last or msg.t_s < getattr(last, "t_s", -math.inf)):
            # A copy, or an answer overtaken by a newer one: it must change nothing (a
            # late copy of a Released would end a grant given since, of a Grant revive
            # a permission given back).
            self.duplicates[msg.kind] += 1
            return []
        self.last_answer = msg
        if isinstance(msg, Grant):
            self.permission.handle(PermEvent.GRANT, now)
            for s in msg.states:  # reload the monitoring model of the other groups' objects
                self.feedback.on_sample(s, now, record=False)
        elif isinstance(msg, Released):
            aux = self.role is GroupRole.AUXILIARY
            self.permission.handle(PermEvent.RELEASED, now)
            self.planner.clear()
            # The arm drops this console's queue; an auxiliary's own setpoints were only
            # stand-ins, and the primary's shared commands still run.
            self.book.clear_from(now, now, own_only=aux)
        elif isinstance(msg, Deny):
            self.permission.handle(PermEvent.DENY, now)
        else:
            self.permission.handle(PermEvent.QUEUED, now)
        return []

    def _on_commands(self, seq: CommandSequence, src: str, now: float) -> list[Outgoing]:
        g = self.group
        if g is None or seq.object_id not in g.objects:
            return []
        if seq.shared and seq.origin != self.id:
            self.feedback.on_shared(seq, src, now)
            return []
        if g.primary == self.id and not seq.shared and self.settings.uses_method:
            self.fusion.take_aux(seq, src, now)
            if self._fuses():
                out = self.fusion.send_ready(now, with_own=not self.permission.relaying)
                self._next_wake = self._wake_time(now)
                return out
        return []

    # -- timers -----------------------------------------------------------------------
    def on_timer(self, now: float) -> list[Outgoing]:
        return repeat(self._on_timer(now), self.settings.copies)

    def _on_timer(self, now: float) -> list[Outgoing]:
        out = self.links.poll(now)
        if self.holding and self._node_silent(now):
            # The node probes every second: silent for a lease, this console's downlink
            # is dark. It does not command blind past a lease (docs/method.md, "Real
            # links"); it gives the permission back and asks again once it hears.
            self.dark_releases += 1
            out += self._release(now)
        if self.primary.lease_ended(now):
            out += self._arbitrate(ArbiterEvent.EXPIRE, now)
        if self.group is not None:
            if self.view.leads_mm and now >= self.primary.next_roles:
                out += self.primary.announce_roles(now)
            out += self._request(now)
            if self.holding and self.role in (GroupRole.PRIMARY, GroupRole.AUXILIARY):
                planned = self.planner.plan(now, self.feedback.latest)
                for ticks, qs in planned.to_fuse:  # the primary's own, into its buffer
                    self.fusion.take_own(ticks, qs, now)
                out += planned.out
                out += self._release_when_done(now)
            if self._fuses():
                out += self.fusion.send_ready(now, with_own=not self.permission.relaying)
        self._next_wake = self._wake_time(now)
        return out

    def _node_silent(self, now: float) -> bool:
        """Whether the node, heard before, has been silent for a lease."""
        return math.isfinite(self._heard_node) and now - self._heard_node > self.settings.lease_s

    def _fuses(self) -> bool:
        return self.view.leads_mm and self.settings.uses_method and self.permission.holds_group

    def _route(self, out: list[Outgoing], now: float) -> list[Outgoing]:
        """Messages of the local arbiter: this console's own answers are taken here."""
        kept: list[Outgoing] = []
        for dst, msg in out:
            if dst == self.id and isinstance(msg, Grant | Queued | Deny | Released):
                self._on_answer(msg, now)
            else:
                kept.append((dst, msg))
        return kept

    def _arbitrate(self, event: ArbiterEvent, now: float, **kw: object) -> list[Outgoing]:
        return self._route(self.primary.arbitrate(event, now, **kw), now)

    def _request(self, now: float) -> list[Outgoing]:
        """Ask for the group's permission if this console wants it and may ask now."""
        g = self.group
        if g is not None and self.permission.relaying:
            if self.intent.wants_control():  # the group's permission is held already
                self.permission.handle(PermEvent.JOIN, now)
            return []
        if g is None or not self.permission.may_ask(now) or self._node_silent(now):
            return []  # (a grant would not reach this console: its downlink is dark)
        mm = self.view.mm
        if mm and g.primary != self.id and self.role is not GroupRole.AUXILIARY:
            return []
        wants = self.intent.wants_control()
        if wants is False:
            return []
        if (
            wants is None
            and not mm
            and not any(
                self.planner.wants_motion(obj, now, self.latest.get(obj)) for obj in g.objects
            )
        ):
            return []  # an SM operator at rest does not ask (it released when done)
        self.permission.handle(PermEvent.ASK, now)
        return self._send_request(g, now)

    def _send_request(self, g: Group, now: float) -> list[Outgoing]:
        req = OperationRequest(
            console_id=self.id, group_id=g.group_id, object_ids=list(g.objects), t_s=now
        )
        if self.primary.arbitrates:  # system mode: the primary is its own node
            return self._arbitrate(ArbiterEvent.REQUEST, now, request=req)
        mm = self.view.mm
        dst = g.primary if (mm and g.primary != self.id and g.primary) else self.node_id
        return [(dst, req)]

    def _ask_for_group(self, req: OperationRequest, src: str, now: float) -> list[Outgoing]:
        """The primary of an MM/SS group asks for its group when an auxiliary asks and
        its own operator does not want control: the auxiliaries join the primary's
        permission (Eqs. 17-19), so an idle primary must not keep them out. Sent before
        the forwarded request, so that the auxiliary joins at once."""
        g = self.group
        if (
            g is None
            or not self.view.leads_mm
            or self.intent.wants_control() is not False
            or not self.primary.forwards(req, src)
            or not self.permission.may_ask(now)
        ):
            return []
        self.permission.handle(PermEvent.RELAY, now)
        return self._send_request(g, now)

    def _release_when_done(self, now: float) -> list[Outgoing]:
        """SM groups (the paper's step 5): release once every sequence is complete and
        stable and the operator's intent is at rest."""
        g = self.group
        if g is None or self.view.mm or not self.holding or not self.intent.releases_at_rest:
            return []
        for obj in g.objects:
            moves = self.planner.wants_motion(obj, now, self.latest.get(obj))
            if moves or not self.planner.settled(obj):
                return []
        self.permission.handle(PermEvent.RELEASE, now)
        self.planner.clear()
        self.releases += 1
        return [(self.node_id, Release(console_id=self.id, group_id=g.group_id, t_s=now))]

    def _wake_time(self, now: float) -> float:
        """When this console next has something to do (timers are events, not polls)."""
        times = [self.links.next_due]
        if self.group is not None:
            if self.view.leads_mm:
                times.append(self.primary.next_roles)
            if not self.permission.holds_group:
                times.append(now + REQUEST_POLL_S)
            elif self.holding and self.role in (GroupRole.PRIMARY, GroupRole.AUXILIARY):
                for obj in self.commanded():
                    t = self.planner.next_send(obj, now)
                    if t is not None:
                        times.append(t)
            if self._fuses():
                deadline = self.fusion.deadline(now)
                if deadline is not None:
                    times.append(deadline)  # the buffered tick's deadline
        t = min(times)
        return max(t, now + WAKE_MIN_S) if t <= now else t
