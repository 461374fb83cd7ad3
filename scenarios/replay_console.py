"""The per-console part of a live-log replay: what a console did with its inputs.

:class:`ConsoleReplay` rebuilds, from the session log, what
:class:`~console.agent.ConsoleAgent` does with the messages it received -- its
predictor and no-sharing shadow, the group it was in, its own and the shared commands
-- prediction only, for :mod:`scenarios.live_score`.
"""

from __future__ import annotations

from collections import Counter, deque

import numpy as np

from console.book import Basis, CommandBook
from console.planning import rejected_ticks
from mmteleop.checks import FloatArray
from mmteleop.errors import ConfigError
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
from robot_model.plant import PlantConfig
from scenarios.trace import ConsoleSample

__all__ = ["ConsoleReplay"]


class ConsoleReplay:
    """What :class:`~console.agent.ConsoleAgent` does with its inputs, prediction only."""

    def __init__(
        self, cid: str, plants: dict[str, PlantConfig], period_s: float, node_id: str = "S"
    ) -> None:
        self.id = cid
        self.plants = plants
        self.period = period_s
        self.node_id = node_id
        self.table: GroupTable | None = None
        self.group: Group | None = None
        self.book = CommandBook(cid, period_s)
        self.windows: deque[tuple[float, float, dict[str, str]]] = deque(maxlen=4)
        self.latest: dict[str, StateSample] = {}
        self.seq_tick: dict[tuple[str, int], int] = {}
        self.own_seen: set[tuple[str, int, int]] = set()
        self.counts: Counter[str] = Counter()
        self.arrivals: list[tuple[float, float, float]] = []  # (t_m, signed, abs) [rad]
        self.skipped = 0  # setpoints the predictor refused (non-agent clients)

    @property
    def object_id(self) -> str | None:
        return self.group.objects[0] if self.group else None

    def _tick(self, t_e: float) -> int:
        return round(t_e / self.period)

    def _window_primary(self, obj: str, t_e: float) -> str | None:
        for t0, t1, primaries in reversed(self.windows):
            if t0 <= t_e < t1:
                return primaries.get(obj)
        return None

    # inputs --------------------------------------------------------------------------------------
    def on_table(self, table: GroupTable, now: float) -> None:
        resent = self.table is not None and self.table.subtask_index == table.subtask_index
        self.table = table
        self.group = table.group_of_console(self.id)
        if not self.windows or self.windows[-1][0] != table.t_start:
            primaries = {o: g.primary for g in table.groups if g.primary for o in g.objects}
            self.windows.append((table.t_start, table.t_end, primaries))
        if not resent:
            self.book.clear_from(table.t_start, now)  # a new sub-task resets every permission
        for obj in self.group.objects if self.group else ():
            self.book.track(obj, self.plants[obj], self.latest.get(obj))

    def on_sample(self, s: StateSample, record: bool = True) -> None:
        old = self.latest.get(s.object_id)
        if old is not None and old.t_m >= s.t_m:
            return
        self.latest[s.object_id] = s
        if s.object_id not in self.book:
            return
        p = self.book.predictor(s.object_id)
        last = p.last_measurement
        if record and last is not None and s.t_m > last.t_m:
            e = p.state_at(s.t_m)[0] - np.asarray(s.q)
            self.arrivals.append((s.t_m, float(e.mean()), float(np.abs(e).mean())))
        self.book.measured(s)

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
                self.on_sample(s, record=False)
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
        sender = seq.origin if src == self.node_id else src
        if sender != seq.origin:
            return
        rows = [
            (self._tick(c.t_e), c.q)
            for c in seq.commands
            if self._window_primary(seq.object_id, c.t_e) == sender
        ]
        if rows:
            try:
                qs = np.asarray([q for _, q in rows], dtype=np.float64)
                self.book.share(seq.object_id, [k for k, _ in rows], qs, now, sender)
            except ConfigError:
                self.skipped += len(rows)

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
        :meth:`~console.agent.ConsoleAgent.basis` says it."""
        obj, g = self.object_id, self.group
        if obj is None or g is None:
            return None
        sole = g.group_kind is not GroupKind.MM_SS or g.primary == self.id
        return self.book.basis(obj, t, sole=sole)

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
