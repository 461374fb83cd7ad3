"""The virtual-time runtime: node, remote sites and consoles over emulated links.

Every party is a sans-IO protocol object (:class:`~mmteleop.parties.Party`). The
runtime owns the only clock: one :class:`~mmteleop.party_events.PartyEvents` of
virtual time, shared in design with the live server. Each message a party returns
is given to the link ``(src, dst)``, whose seeded delay model yields zero (lost),
one or two (duplicated) delivery times; deliveries are items, so messages reorder
as the delays say. A party's timer is an item at its ``next_timer()``. A recorder
item every sample period reads the ground truth of each arm and every console's
predicted-now state into the :class:`Trace` (ground truth is used only for scoring).

Same scenario and seed -> the same run, bit for bit.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from mmteleop.console.agent.agent import ConsoleAgent
from mmteleop.console.agent.book import GhostBasis
from mmteleop.messages import BaseMessage
from mmteleop.parties import Party
from mmteleop.party_events import PartyEvents, PartyTimer
from mmteleop.scenarios.schema.agents import build_agent, build_node, build_remote
from mmteleop.scenarios.schema.config import Scenario
from mmteleop.scenarios.schema.trace import ConsoleSample, Trace
from mmteleop.server.links import LinkTable

RECORD_TOL_S = 1e-9  # [s] a record time this close past the end still counts


# Event payloads: named tuples, since one is made for every message and timer.
class _Deliver(NamedTuple):
    dst: str
    src: str
    msg: BaseMessage


class _Record(NamedTuple):
    pass


class GhostRecord(NamedTuple):
    """What one console's ghost rested on at one recorded sample (audit)."""

    t: float  # [s]
    obj: str  # the object it predicts
    t_m: float | None  # [s] the measurement the prediction is anchored on
    basis: GhostBasis
    known_until_s: float | None  # [s] end of the known commands after the measurement


@dataclass
class RunStats:
    """What the run cost."""

    events: int = 0
    messages: int = 0
    lost: int = 0
    wall_s: float = 0.0
    plant_wall_s: float = 0.0
    by_kind: dict[str, int] = field(default_factory=dict)


class VirtualRun:
    """One scenario in virtual time."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        duration_s: float | None = None,
        seed: int | None = None,
        event_log: bool = False,
        record_period_s: float = 0.25,
        audit: bool = False,
        record_messages: bool = False,
    ) -> None:
        self.scenario = sc = scenario if duration_s is None else scenario.with_duration(duration_s)
        self.seed = sc.seed if seed is None else seed
        self.duration_s = sc.duration_s
        m = sc.method
        console_ids = [c.id for c in sc.consoles]
        object_ids = [o.id for o in sc.objects]
        self.node = build_node(sc)
        self.remotes = {g: build_remote(sc, g, audit=audit) for g in object_ids}
        starts = sorted(t for st in sc.subtasks for t in st.starts)
        self.consoles: dict[str, ConsoleAgent] = {
            c.id: build_agent(sc, c.id, journal=audit) for c in sc.consoles
        }
        self.parties: dict[str, Party] = {self.node.id: self.node, **self.remotes, **self.consoles}
        self.links = LinkTable.from_config(sc.link_config(), seed=self.seed)
        self.events: PartyEvents[_Deliver | _Record] = PartyEvents(self.parties)
        self.trace = Trace(sc.name, self.seed, self.duration_s, console_ids, object_ids)
        self.trace.set_periods(
            [(st.t_start, st.t_end, (st.primaries or {}).get(object_ids[0])) for st in sc.subtasks],
            starts,
        )
        self.stats = RunStats()
        self.log: list[tuple[float, str, str, str]] | None = [] if event_log else None
        # Every message sent, when asked for (a recording of the run): (t, src, dst, msg).
        self.sent: list[tuple[float, str, str, BaseMessage]] | None = (
            [] if record_messages else None
        )
        # Recording grid: a multiple of the downlink period (truth is kept per sample).
        self._sample_dt = m.sample_period_s * max(1, round(record_period_s / m.sample_period_s))
        self._next_delay_sample = 0.0
        self._truth_hist: dict[str, dict[int, np.ndarray]] = {g: {} for g in self.remotes}
        # Paper-style error: prediction for t_m held when the measurement of t_m arrived.
        self.arrival_err: dict[str, list[tuple[float, float, float]]] = {c: [] for c in console_ids}
        for agent in self.consoles.values():
            agent.arrival_grid_s = self._sample_dt  # only these arrivals are scored (_record)
        # Audit: per console and sample, (t, t_m of the anchoring measurement, basis).
        self.audit = audit
        self.ghost_log: dict[str, list[GhostRecord]] = {c: [] for c in console_ids}

    # -- plumbing ---------------------------------------------------------------------
    def _send(self, src: str, outs: list[tuple[str, BaseMessage]], now: float) -> None:
        if not outs:
            return
        stats, parties, link, by_kind = (
            self.stats,
            self.parties,
            self.links.link,
            self.stats.by_kind,
        )
        schedule, sent = self.events.schedule, self.sent
        for dst, msg in outs:
            if dst not in parties:
                continue
            times = link(src, dst).transmit(now)
            stats.messages += 1
            kind = getattr(msg, "kind", type(msg).__name__)
            by_kind[kind] = by_kind.get(kind, 0) + 1
            if sent is not None:
                sent.append((now, src, dst, msg))
            if not times:
                stats.lost += 1
            for t in times:
                schedule(t if t > now else now, _Deliver(dst, src, msg))

    def _handle(self, t_due: float, now: float, ev: _Deliver | _Record | PartyTimer) -> None:
        if type(ev) is _Deliver:
            dst, src, msg = ev
            if self.log is not None:
                self.log.append((now, src, dst, getattr(msg, "kind", "")))
            outs = self.parties[dst].handle(msg, src, now)
            if outs:
                self._send(dst, outs, now)
            self.events.arm(dst)
        elif isinstance(ev, PartyTimer):
            if self.events.fire(ev, t_due):
                self._send(ev.party, self.parties[ev.party].on_timer(now), now)
                self.events.arm(ev.party)
        else:
            self._record(now)
            nxt = now + self._sample_dt
            if nxt <= self.duration_s + RECORD_TOL_S:
                self.events.schedule(nxt, _Record())

    def _record(self, now: float) -> None:
        truth = {}
        t0 = time.perf_counter()
        for g, r in self.remotes.items():
            self._send(g, r.run_to(now), now)
            truth[g] = np.array(r.plant.q)
        self.stats.plant_wall_s += time.perf_counter() - t0
        samples = {}
        for cid, c in self.consoles.items():
            obj = c.object_id
            if obj is None:
                samples[cid] = ConsoleSample(None, None, None, None)
                continue
            last = c.latest.get(obj)
            if self.audit:
                m = c.book.predictor(obj).last_measurement if obj in c.book else None
                b = c.basis(now)
                self.ghost_log[cid].append(
                    GhostRecord(now, obj, None if m is None else m.t_m, b.kind, b.known_until_s)
                )
            samples[cid] = ConsoleSample(
                obj,
                c.predicted_now(now),
                None if last is None else np.asarray(last.q),
                c.predicted_now(now, shadow=True),
            )
            for o, t_m, q_pred in c.arrivals:
                kf = t_m / self._sample_dt
                q_true = self._truth_hist[o].get(round(kf)) if abs(kf - round(kf)) < 1e-6 else None
                if q_true is not None:
                    e = q_pred - q_true
                    self.arrival_err[cid].append((t_m, float(e.mean()), float(np.abs(e).mean())))
            c.arrivals.clear()
        self.trace.add_sample(now, truth, samples)
        k = round(now / self._sample_dt)
        for g in self.remotes:
            hist = self._truth_hist[g]
            hist[k] = truth[g]
            hist.pop(k - 2000, None)  # keep 100 s of history
        if now >= self._next_delay_sample:
            self._next_delay_sample = now + 1.0
            for cid, c in self.consoles.items():
                self._record_delays(cid, c, now)

    def _record_delays(self, cid: str, c: ConsoleAgent, now: float) -> None:
        obj, g = c.object_id, c.group
        if obj is None or g is None:
            return
        up, down = c.delays.stat(cid, obj), c.delays.stat(obj, cid)
        peers = [c.delays.stat(cid, k) for k in g.consoles if k != cid]
        if up is None or down is None or (peers and any(p is None for p in peers)):
            return
        tau_c = float(np.mean([p.mean_s for p in peers if p is not None])) if peers else 0.0
        self.trace.add_delay(cid, now, tau_c, up.mean_s, down.mean_s)

    # -- running ----------------------------------------------------------------------
    def run(self, progress: Callable[[float], None] | None = None) -> Trace:
        """Run to the end of the scenario; returns the recorded trace."""
        t_wall = time.perf_counter()
        for pid in self.parties:
            self.events.arm(pid)
        self.events.schedule(0.0, _Record())
        step = max(1.0, self.duration_s / 100)
        t = 0.0
        while t < self.duration_s:
            t = min(self.duration_s, t + step)
            self.stats.events += self.events.run_due(t, self._handle)
            if progress is not None:
                progress(t)
        self._finish()
        self.stats.wall_s = time.perf_counter() - t_wall
        return self.trace

    def _finish(self) -> None:
        for cid, c in self.consoles.items():
            self.trace.add_count(cid, "sent", c.counts.sent)
            self.trace.add_count(cid, "rejected", c.counts.rejected)
            self.trace.add_count(cid, "fused", c.counts.fused)
            self.trace.add_count(cid, "late", c.counts.late)
            for aux, n in c.aux_late.items():
                self.trace.add_count(aux, "late", n)
