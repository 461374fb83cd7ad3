"""The per-console part of a live-log replay: what a console did with its inputs.

:class:`ConsoleReplay` rebuilds, from the session log, what
:class:`~console.agent.ConsoleAgent` does with the messages it received -- its
predictor and no-sharing shadow, the group it was in, its own and the shared commands
-- prediction only, for :mod:`scenarios.live_score`.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Hashable

import numpy as np

from console.planning import forget_ticks, measurement_of, predictor_pair, rejected_ticks
from mmteleop.errors import ConfigError
from mmteleop.messages import (
    CommandSequence,
    DelayRow,
    Grant,
    Group,
    GroupTable,
    Rejection,
    Released,
    ReleaseReason,
    StateSample,
)
from robot_model.model import FloatArray
from robot_model.plant import Measurement, PlantConfig
from robot_model.predictor import FastPredictor
from scenarios.trace import ConsoleSample

__all__ = ["ConsoleReplay"]


class ConsoleReplay:
    """What :class:`~console.agent.ConsoleAgent` does with its inputs, prediction only."""

    def __init__(self, cid: str, plants: dict[str, PlantConfig], period_s: float) -> None:
        self.id = cid
        self.plants = plants
        self.period = period_s
        self.table: GroupTable | None = None
        self.group: Group | None = None
        self.pred: dict[str, FastPredictor] = {}
        self.shadow: dict[str, FastPredictor] = {}
        self.latest: dict[str, StateSample] = {}
        self.pending: dict[str, Measurement] = {}  # the shadow is brought up to date lazily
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

    # inputs --------------------------------------------------------------------------------------
    def on_table(self, table: GroupTable, now: float) -> None:
        self.table = table
        self.group = table.group_of_console(self.id)
        for p in [*self.pred.values(), *self.shadow.values()]:
            p.clear_after(now)  # a new sub-task resets every permission
        for obj in self.group.objects if self.group else ():
            if obj not in self.pred:
                self.pred[obj], self.shadow[obj] = predictor_pair(
                    self.plants[obj], self.latest.get(obj)
                )

    def on_sample(self, s: StateSample, record: bool = True) -> None:
        old = self.latest.get(s.object_id)
        if old is not None and old.t_m >= s.t_m:
            return
        self.latest[s.object_id] = s
        p = self.pred.get(s.object_id)
        if p is None:
            return
        last = p.last_measurement
        if record and last is not None and s.t_m > last.t_m:
            e = p.state_at(s.t_m)[0] - np.asarray(s.q)
            self.arrivals.append((s.t_m, float(e.mean()), float(np.abs(e).mean())))
        m = measurement_of(s)
        p.update(m)
        self.pending[s.object_id] = m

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
            for p in [*self.pred.values(), *self.shadow.values()]:
                p.clear_after(now)

    def on_received_commands(self, seq: CommandSequence) -> None:
        g = self.group
        if g is None or seq.object_id not in g.objects or not seq.shared or g.primary == self.id:
            return  # only shared intent from the primary enters the prediction
        p = self.pred.get(seq.object_id)
        if p is not None:
            self._replace(p, seq)

    def on_own_commands(self, seq: CommandSequence) -> None:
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
        p, sh = self.pred.get(seq.object_id), self.shadow.get(seq.object_id)
        if p is None or sh is None or not seq.commands:
            return
        keys: list[Hashable] = [("own", k) for k in ks]
        t_es = np.array([k * self.period for k in ks])
        qs = np.array([c.q for c in seq.commands], dtype=np.float64)
        try:
            sh.add_setpoint_array(keys, t_es, qs)
            if seq.shared:
                self._replace(p, seq)  # the primary's fused commands replace its own
            else:
                p.add_setpoint_array(keys, t_es, qs)
        except ConfigError:
            self.skipped += len(ks)  # e.g. an out-of-limit target the arm refused

    def _replace(self, p: FastPredictor, seq: CommandSequence) -> None:
        rows = [
            (("own", self._tick(c.t_e)), ("fused", self._tick(c.t_e)), c.t_e, c.q)
            for c in seq.commands
        ]
        try:
            p.replace_setpoints(rows)
        except ConfigError:
            self.skipped += len(rows)

    def on_rejection(self, rej: Rejection) -> None:
        self.counts["rejected"] += 1
        if rej.reason.value == "late":
            self.counts["late"] += 1
        obj = rej.rejected_by if rej.rejected_by in self.pred else self.object_id
        if rej.seq_id is None or obj not in self.pred:
            return
        ticks = rejected_ticks(self.seq_tick, rej.seq_id, rej.index)
        forget_ticks((self.pred[obj], self.shadow[obj]), ticks)

    # outputs -------------------------------------------------------------------------------------
    def _now(self, table: dict[str, FastPredictor], obj: str, t: float) -> FloatArray | None:
        p = table.get(obj)
        last = None if p is None else p.last_measurement
        if p is None or last is None or t < last.t_m:
            return None
        return p.state_at(t)[0]

    def sample(self, t: float) -> ConsoleSample | None:
        obj = self.object_id
        if obj is None:
            return None
        if obj in self.pending and obj in self.shadow:
            self.shadow[obj].update(self.pending.pop(obj))
        last = self.latest.get(obj)
        return ConsoleSample(
            obj,
            self._now(self.pred, obj, t),
            None if last is None else np.asarray(last.q),
            self._now(self.shadow, obj, t),
        )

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
