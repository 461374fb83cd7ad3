"""The per-console part of a live-log replay: what a console did with its inputs.

:class:`ConsoleReplay` rebuilds, from the session log, what
:class:`~mmteleop.console.agent.agent.ConsoleAgent` does with the messages it received -- its
predictor and no-sharing shadow, the group it was in, its own and the shared commands
-- prediction only, for :mod:`mmteleop.scenarios.scoring.live_score`. It composes the agent's own
parts for that (docs/architecture.md, "Inside a console agent"): the
:class:`~mmteleop.console.agent.group_view.GroupView` takes the tables, the
:class:`~mmteleop.console.agent.feedback.Feedback` intake takes the samples and the shared
commands into a :class:`~mmteleop.console.agent.book.CommandBook`. What the log holds that an agent
never sees (its own sent sequences, every refusal as logged) it books itself.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping

import numpy as np

from mmteleop.checks import FloatArray
from mmteleop.console.agent.book import Basis, CommandBook
from mmteleop.console.agent.context import PartContext
from mmteleop.console.agent.delay_upkeep import DelayUpkeep
from mmteleop.console.agent.feedback import Feedback
from mmteleop.console.agent.group_view import GroupView
from mmteleop.console.agent.sent_log import SentLog
from mmteleop.console.agent.settings import AgentSettings
from mmteleop.console.agent.timing import Timing
from mmteleop.console.rules.planning import rejected_ticks
from mmteleop.errors import ConfigError
from mmteleop.estimators import RunningMax
from mmteleop.messages import (
    CommandSequence,
    DelayRow,
    Grant,
    Group,
    GroupKind,
    GroupTable,
    Rejection,
    RejectReason,
    Released,
    ReleaseReason,
    StateSample,
)
from mmteleop.method import ShareRoute
from mmteleop.robot_model.plant import PlantConfig
from mmteleop.scenarios.schema.trace import ConsoleSample

__all__ = ["ConsoleReplay"]


class ConsoleReplay:
    """What :class:`~mmteleop.console.agent.agent.ConsoleAgent` does with its inputs, prediction
    only."""

    def __init__(
        self, cid: str, plants: dict[str, PlantConfig], period_s: float, node_id: str = "S"
    ) -> None:
        self.id = cid
        self.plants = plants
        self.period = period_s
        self.node_id = node_id
        # Shared commands are logged as the node relays them, or as a primary sends them.
        cfg = AgentSettings(command_period_s=period_s, share_route=ShareRoute.NODE)
        self.view = GroupView(cid)
        self.book = CommandBook(cid, period_s)
        links = DelayUpkeep(cid, [cid], list(plants), node_id, cfg, RunningMax)
        ctx = PartContext(me=cid, node_id=node_id, settings=cfg, view=self.view, links=links,
                          timing=Timing(self.view, links, cfg), book=self.book,
                          sent=SentLog())  # fmt: skip
        self.feedback = Feedback(ctx, plants)
        self.seq_tick: dict[tuple[str, int], int] = {}
        self.own_seen: set[tuple[str, int, int]] = set()
        self.counts: Counter[str] = Counter()
        self.arrivals: list[tuple[float, float, float]] = []  # (t_m, signed, abs) [rad]
        self.skipped = 0  # setpoints the predictor refused (non-agent clients)

    @property
    def table(self) -> GroupTable | None:
        return self.view.table

    @property
    def group(self) -> Group | None:
        return self.view.group

    @property
    def latest(self) -> Mapping[str, StateSample]:
        """The newest sample of every object (the intake's, read-only)."""
        return self.feedback.latest

    @property
    def object_id(self) -> str | None:
        return self.view.object_id

    def _tick(self, t_e: float) -> int:
        return round(t_e / self.period)

    # inputs --------------------------------------------------------------------------------------
    def on_table(self, table: GroupTable, now: float) -> None:
        resent = self.view.take_table(table)
        if not resent:
            self.book.clear_from(table.t_start, now)  # a new sub-task resets every permission
        for obj in self.group.objects if self.group else ():
            self.book.track(obj, self.plants[obj], self.latest.get(obj))

    def on_sample(self, s: StateSample, now: float, record: bool = True) -> None:
        """A state sample, as the agent's intake takes it; its arrival error is kept."""
        arrivals = self.feedback.arrivals
        self.feedback.on_sample(s, now, record=record)
        for _, t_m, q_pred in arrivals:
            e = q_pred - np.asarray(s.q)
            self.arrivals.append((t_m, float(e.mean()), float(np.abs(e).mean())))
        arrivals.clear()

    def on_answer(self, msg: Grant | Released, now: float) -> None:
        t = self.table
        switch = isinstance(msg, Released) and msg.reason is ReleaseReason.SUBTASK_SWITCH
        if (
            t is None
            or msg.t_s < t.t_start
            or (switch and msg.t_s <= t.t_start)
            or (self.group is not None and msg.group_id != self.group.group_id)
            or msg.console_id != self.id
        ):
            return  # an earlier sub-task's answer, or one the primary relays for others
        if isinstance(msg, Grant):
            for s in msg.states:
                self.on_sample(s, now, record=False)
        else:
            g = self.group
            aux = g is not None and g.group_kind is GroupKind.MM_SS and g.primary != self.id
            self.book.clear_from(now, now, own_only=aux)

    def on_received_commands(self, seq: CommandSequence, src: str, now: float) -> None:
        g = self.group
        if (
            g is None
            or seq.object_id not in g.objects
            or not seq.shared
            or seq.origin == self.id
            or seq.object_id not in self.book
        ):
            return  # only shared intent from the primary enters the prediction
        try:
            self.feedback.on_shared(seq, src, now)
        except ConfigError:  # the predictor refused them (non-agent clients)
            sender = seq.origin if src == self.node_id else src
            obj = seq.object_id
            self.skipped += sum(
                self.view.window_primary(obj, c.t_e) == sender for c in seq.commands
            )

    def on_own_commands(self, seq: CommandSequence, now: float, *, direct: bool) -> None:
        """The console's own sequence (``direct``: it went straight to the arm)."""
        # A primary sends each fused chunk to the arm and to the consoles (or the
        # node): apply it once. (seq_id, index) alone recurs: ids restart per sub-task.
        ks = [self._tick(c.t_e) for c in seq.commands]
        key = (seq.seq_id, seq.commands[0].index if seq.commands else -1, ks[0] if ks else -1)
        if key in self.own_seen:
            return
        self.own_seen.add(key)
        for c, k in zip(seq.commands, ks, strict=True):
            self.seq_tick[(seq.seq_id, c.index)] = k
        self.counts["sent"] += len(seq.commands)
        if seq.shared and len(seq.fused_from) >= 2:
            self.counts["fused"] += len(seq.commands)
        obj = seq.object_id
        if obj not in self.book or not seq.commands:
            return
        qs = np.array([c.q for c in seq.commands], dtype=np.float64)
        try:
            # A primary's own plan is not in the log: its fused sequences stand for it
            # (in the shadow too) and are what runs.
            self.book.plan(obj, ks, qs, now, sent=direct and not seq.shared)
            if seq.shared:
                self.book.share(obj, ks, qs, now, self.id)
        except ConfigError:
            self.skipped += len(ks)  # e.g. an out-of-limit target the arm refused

    def on_rejection(self, rej: Rejection, now: float) -> None:
        self.counts["rejected"] += 1
        if rej.reason is RejectReason.LATE:
            self.counts["late"] += 1
        obj = rej.rejected_by if rej.rejected_by in self.book else self.object_id
        if rej.seq_id is None or obj is None:
            return
        self.book.forget(obj, rejected_ticks(self.seq_tick, rej.seq_id, rej.index), now)

    # outputs -------------------------------------------------------------------------------------
    def _now(self, obj: str, t: float, shadow: bool) -> FloatArray | None:
        if obj not in self.book:
            return None
        p = self.book.shadow(obj) if shadow else self.book.predictor(obj)
        last = p.last_measurement
        if last is None or t < last.t_m:
            return None
        return p.state_at(t)[0]

    def sample(self, t: float) -> ConsoleSample | None:
        obj = self.object_id
        if obj is None:
            return None
        last = self.latest.get(obj)
        return ConsoleSample(
            obj,
            self._now(obj, t, shadow=False),
            None if last is None else np.asarray(last.q),
            self._now(obj, t, shadow=True),
        )

    def basis(self, t: float) -> Basis | None:
        """What the console's ghost rests on at ``t`` (None outside any group), as
        :meth:`~mmteleop.console.agent.agent.ConsoleAgent.basis` says it."""
        obj = self.object_id
        if obj is None:
            return None
        return self.book.basis(obj, t, sole=self.view.sole_commander)

    def delays(self, row: DelayRow) -> tuple[float | None, float, float] | None:
        obj, g = self.object_id, self.group
        if obj is None or g is None:
            return None
        up, down = row.to_objects.get(obj), row.from_objects.get(obj)
        peers = [row.to_consoles.get(k) for k in g.consoles if k != self.id]
        if up is None or down is None or any(p is None for p in peers):
            return None
        tau_c = float(np.mean([p for p in peers if p is not None])) if peers else 0.0
        return tau_c, up, down
