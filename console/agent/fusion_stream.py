"""The primary's fused command stream (Eq. 24).

The primary keeps its own and the auxiliaries' setpoints per tick. A tick is sent
as soon as the primary's own setpoint and every recently active auxiliary's are in,
and at the latest when it must leave to reach the arm and every auxiliary (Eq. 20)
before it runs (a bound of the slowest of those links, :meth:`Timing.fusion_reach`).
The primary plans its own ticks at ``t_e - tau_T`` (Eq. 23) and the auxiliaries
plan theirs to be at the primary by then, so a tick is normally complete, fused and
forwarded at once. The fused chunk passes the same speed and acceleration bounds
as any plan and goes to the object and, as shared intent, to the other group
consoles. Auxiliary setpoints for a tick already sent are late.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from mmteleop.checks import FloatArray
from mmteleop.console.agent.book import Held
from mmteleop.console.agent.context import PartContext
from mmteleop.console.agent.settings import SENT_KEEP_S
from mmteleop.console.rules.fusion import fuse
from mmteleop.console.rules.planning import make_command, track_many
from mmteleop.messages import Command, CommandSequence
from mmteleop.method import ShareRoute
from mmteleop.parties import Outgoing
from mmteleop.recent import Recent

TAKEN_MEMORY = 256  # auxiliary sequences whose indices are remembered (copies ignored)
TAKEN_KEEP_S = SENT_KEEP_S  # [s] one not heard of for longer is forgotten (copies come sooner)
TAKEN_INDICES = 6000  # of one sequence, the latest indices remembered (5 min at 20 Hz)


@dataclass(slots=True)
class FusionCounts:
    """What the fused stream counted (owned by it; the agent shows them read-only)."""

    fused: int = 0  # fused setpoints sent with more than one contributor (Eq. 24)
    skipped: int = 0  # own setpoints planned for a tick already sent
    duplicates: int = 0  # auxiliary setpoints received again and ignored
    late: Counter[str] = field(default_factory=Counter)  # late auxiliary setpoints, by origin


class FusionStream:
    """The fusion buffers and the fused stream of one primary console."""

    def __init__(self, ctx: PartContext, weights: Mapping[str, float]) -> None:
        self.me = ctx.me
        self._node_id = ctx.node_id
        self._settings = ctx.settings
        self._view = ctx.view
        self._timing = ctx.timing
        self._book = ctx.book
        self._sent = ctx.sent
        self._weights = weights
        self.counts = FusionCounts()
        self._own: dict[int, FloatArray] = {}
        self._aux: dict[str, dict[int, FloatArray]] = defaultdict(dict)
        self._aux_seen: dict[str, float] = {}
        # (origin, seq_id) -> (index, t_e) taken, to ignore copies: a sequence not
        # heard of for TAKEN_KEEP_S is forgotten, and the least recent beyond TAKEN_MEMORY.
        self._taken: Recent[tuple[str, str], set[tuple[int, float]]] = Recent(
            TAKEN_KEEP_S, TAKEN_MEMORY
        )
        self._sent_tick: int | None = None  # the latest tick sent
        self._fused_no = 0
        self._fq: FloatArray | None = None  # the last fused setpoint sent, and its rate
        self._fv: FloatArray | None = None
        self._fq_tick = -1

    def reset(self) -> None:
        """A new group table: nothing buffered carries over."""
        self._own.clear()
        self._aux.clear()
        self._sent_tick = None
        self._fq = None

    def re_anchor(self) -> None:
        """Start the next fused chunk from the re-anchored prediction (after a refusal)."""
        self._fq = None

    def take_own(self, ticks: list[int], qs: FloatArray, now: float) -> None:
        """The primary's own planned setpoints (into the buffer, not onto the wire).

        A tick at or before the latest one sent (an auxiliary's tick forwarded at its
        deadline before the primary planned its own earlier ones) is skipped, and its
        stand-in leaves the book: nothing runs at it, the arm holds, and a ghost that
        kept the stand-in would show the arm moving (docs/method.md, "Real links").
        """
        skipped: list[int] = []
        for k, q in zip(ticks, qs, strict=True):
            if self._sent_tick is not None and k <= self._sent_tick:
                self.counts.skipped += 1  # already sent (forwarded at its deadline)
                skipped.append(k)
            else:
                self._own[k] = q
        obj = self._view.object_id
        if skipped and obj is not None:
            gone = [k for k in skipped if self._book.held(obj, k) is Held.GUESS]
            self._book.forget(obj, gone, now)

    def take_aux(self, seq: CommandSequence, src: str, now: float) -> None:
        """An auxiliary's setpoints (Eq. 23: auxiliary commands go to the primary)."""
        period = self._settings.command_period_s
        self._aux_seen[src] = now
        taken = self._taken.touch((src, seq.seq_id), now, set)
        for c in seq.commands:
            key = (c.index, c.t_e)
            if key in taken:  # a copy: neither a new setpoint nor a late one
                self.counts.duplicates += 1
                continue
            taken.add(key)
            if len(taken) > 2 * TAKEN_INDICES:  # a long sequence: keep its latest indices
                floor = c.index - TAKEN_INDICES
                taken.intersection_update({k for k in taken if k[0] > floor})
            k = round(c.t_e / period)
            if self._sent_tick is not None and k <= self._sent_tick:
                self.counts.late[src] += 1
            else:
                self._aux[src][k] = np.asarray(c.q)

    def _active(self, now: float) -> list[str]:
        """The auxiliaries heard within ``active_aux_s``: only their ticks are waited
        for and sent (:meth:`send_ready`)."""
        g, horizon = self._view.group, self._settings.active_aux_s
        consoles = g.consoles if g is not None else ()
        return [c for c, t in self._aux_seen.items() if now - t <= horizon and c in consoles]

    def deadline(self, now: float) -> float | None:
        """When the oldest buffered tick :meth:`send_ready` would send must leave at the
        latest [s] (``None``: none). The ticks of an auxiliary no longer active are left
        out, as :meth:`send_ready` leaves them: counted, such a tick kept the deadline
        in the past for good, and the console's timer due at every wake (a busy loop
        that starved the event loop of every console in the process)."""
        pending = [min(d) for d in (self._own, *(self._aux[c] for c in self._active(now))) if d]
        if not pending:
            return None
        reach = self._timing.fusion_reach()
        if reach is None:
            return None
        return min(pending) * self._settings.command_period_s - reach

    def drop_own(self) -> None:
        """The primary's operator stopped commanding: its buffered ticks are not sent."""
        self._own.clear()

    def send_ready(self, now: float, *, with_own: bool = True) -> list[Outgoing]:
        """Fuse and send every tick that is complete or at its deadline (Eq. 24).

        ``with_own``: whether the primary contributes a stream of its own. A primary that
        relays for its auxiliaries (its operator does not want control) contributes
        nothing: a tick is complete once every active auxiliary's is in, and Eq. 24
        runs without the primary's term (docs/method.md, "Fusion").
        """
        obj, g = self._view.object_id, self._view.group
        if obj is None or g is None or not (self._own or any(self._aux.values())):
            return []
        cfg = self._settings
        period = cfg.command_period_s
        reach = self._timing.fusion_reach()
        if reach is None:
            return []
        active = self._active(now)
        # Every tick someone planned is sent, in order: the primary's own, and
        # auxiliary-only ticks (forwarded unchanged, e.g. before the primary's stream
        # starts after a hand-over), so no console waits for a command that never comes.
        ready: list[int] = []
        wanted = set(self._own)
        for c in active:
            wanted.update(self._aux[c])
        for k in sorted(wanted):
            complete = (k in self._own or not with_own) and all(k in self._aux[c] for c in active)
            if complete or now >= k * period - reach - 1e-9:
                ready.append(k)
            else:
                break
        if not ready:
            return []
        own = {k: self._own.pop(k) for k in ready if k in self._own}
        streams: dict[str, dict[int, FloatArray]] = {self.me: own}
        for c, cmds in self._aux.items():
            mine = {k: cmds.pop(k) for k in ready if k in cmds}
            if mine:
                streams[c] = mine
        weights = {c: self._weights.get(c, 1.0) for c in streams}
        result = fuse(self.me, streams, weights)
        self._sent_tick = max(ready) if self._sent_tick is None else max(self._sent_tick, *ready)
        for c in list(self._aux):  # anything older than what was sent can only be late now
            stale = [k for k in self._aux[c] if k <= self._sent_tick]
            for k in stale:
                del self._aux[c][k]
                self.counts.late[c] += 1
        self._fused_no += 1
        p = self._book.predictor(obj)
        ticks = result.ticks.tolist()
        if self._fq is None or self._fq_tick != ticks[0] - 1:
            t0 = (ticks[0] - 1) * period
            anchor = p.last_measurement.t_m if p.last_measurement else t0
            self._fq, self._fv = p.state_at(max(t0, anchor))
        # Safety stage: the fused stream stays inside the same speed/acceleration
        # bounds as each console's own plan, also when contributors join or leave.
        fv0 = self._fv if self._fv is not None else np.zeros_like(self._fq)
        fq, fv = track_many(
            self._fq, fv0, np.asarray(result.commands), p.arm.limits.velocity, period
        )
        self._fq, self._fv = fq[-1], fv[-1]
        sid = f"{self.me}-F{self._fused_no}"
        contributors: set[str] = set()
        fused: list[Command] = []
        for i, (k, who) in enumerate(zip(ticks, result.contributors, strict=True)):
            if len(who) > 1:
                self.counts.fused += 1
            contributors.update(who)
            fused.append(make_command(i, fq[i], k * period, now))
        self._sent.planned(sid, 0, ticks, now)
        self._fq_tick = ticks[-1]
        seq = CommandSequence(
            seq_id=sid,
            origin=self.me,
            object_id=obj,
            commands=fused,
            shared=True,
            fused_from=sorted(contributors),
        )
        self._book.share(obj, ticks, fq, now, self.me)  # its own fused stream is what runs
        self._sent.sent(sid, 0, now)
        out: list[Outgoing] = [(obj, seq)]
        if cfg.share_route is ShareRoute.NODE:
            out.append((self._node_id, seq))
        else:
            out += [(c, seq) for c in g.consoles if c != self.me]
        return out
