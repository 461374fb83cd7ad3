"""The live runtime: the node and the remote sites on a clock, links emulated, consoles on sockets.

Theory of operation
-------------------
The engine hosts the sans-IO parties of the server side (the mediation node ``S``
and one :class:`~mmteleop.server.remote.RemoteSite` per object) exactly as
:class:`mmteleop.scenarios.virtual.runner.VirtualRun` does, and stands in for the network between
every pair of parties. The consoles are remote: their messages come in through
:meth:`LiveEngine.ingress` (WebSocket or REST), and messages for them go out
through a *sink* registered by their socket (:meth:`connect`).

One event core, :class:`~mmteleop.party_events.PartyEvents` (the virtual-time
runner's too), holds three kinds of items:

* deliveries: a message ``src -> dst`` due at ``t_send + delay`` where the delay
  comes from the scenario's emulated link ``(src, dst)`` (:class:`LinkTable`; lost
  or duplicated as the link says); zero when emulation is off. Console <->
  console messages (shared intent, roles, auxiliary commands, probes) are relayed
  the same way with that pair's delay;
* party timers at each party's ``next_timer()`` (a stale one is skipped);
* plant steps every ``plant_step_s``, so the arms stay in step with the clock.

:meth:`pump` runs every item due at or before ``now`` in time order, each at its own
due time (so emulated delays are exact in every stamp), records how late it ran
(lag), and flushes the session log. The asyncio driver in :mod:`mmteleop.server.live.app`
calls it when the earliest item is due; tests call it after moving a virtual clock.

What the engine adds around the protocol objects (without changing them):

* a (re)connecting console is sent the current :class:`GroupTable` from ``S`` (the
  node sends it only at sub-task switches);
* e-stop: latched on every arm at once (the server hosts the arms: a local,
  undelayed safety channel), every socket told who pressed it; operation
  requests reaching ``S`` while latched are denied (``estopped``); only
  :meth:`reset` clears it (the latch and its reset rule: :mod:`mmteleop.server.live.estop`);
* the roles each primary announces are remembered (observers may not command);
* the ingress authority the guard asks about (who is primary, who may command,
  grace after a switch or a release): :class:`~mmteleop.server.live.rights.Rights`, fed
  from the tables, permissions and releases going by.

The session state document is :func:`mmteleop.server.live.snapshot.session_snapshot`.
"""

from __future__ import annotations

import contextlib
import json
import math
import traceback
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

from mmteleop import wire
from mmteleop.errors import MMTeleopError
from mmteleop.messages import (
    BaseMessage,
    DelayEcho,
    Deny,
    DenyReason,
    GroupRoles,
    GroupTable,
    OperationRequest,
    Permission,
    Release,
    StateSample,
    encode,
)
from mmteleop.method import ArbiterMode
from mmteleop.parties import NODE_ID, Party
from mmteleop.party_events import PartyEvents, PartyTimer
from mmteleop.scenarios.schema.agents import build_node, build_remote
from mmteleop.scenarios.schema.config import Scenario
from mmteleop.server.links import LinkTable
from mmteleop.server.live.estop import Estop, EstopLatch
from mmteleop.server.live.faults import EngineFailed, Failure, LagStats
from mmteleop.server.live.rights import Rights
from mmteleop.server.live.sessionlog import SessionLog
from mmteleop.server.live.sockets import Sink, Sockets

SERVER_ID = "server"
"""Who the server itself is in the log and in notices (e-stop on failure)."""


class _PlantStep(NamedTuple):
    pass


@dataclass(frozen=True)
class _Delivery:
    src: str
    dst: str
    msg: BaseMessage
    text: str  # the message's JSON, encoded once
    t_sent: float


class LiveEngine:
    """Node + remote sites + emulated links, driven by whoever owns the clock.

    Args:
        scenario: the scenario (parties, links, schedule, method settings).
        log: the session log.
        emulate: apply the links' emulated delays (False: deliver at once).
        lease_s: permission lease [s] (default: the scenario's).
        seed: link seed (default: the scenario's).
        t0: session time at start [s] (a resumed session continues).
        resume: latest logged state sample per object; the arms start there.
        plant_step_s: plant stepping period [s].
        lag_warn_s: lags above this are counted and logged [s].
        max_commands: most setpoints in one command sequence (the guard's limit).
        max_horizon_s: how far ahead of now a setpoint's ``t_e`` may be [s].
        max_queued: most setpoints queued at one arm.
        warmup_s: echoes of node probes sent this soon after a console connected are
            discarded (:meth:`connect`) [s].
    """

    def __init__(
        self,
        scenario: Scenario,
        log: SessionLog,
        *,
        emulate: bool = True,
        lease_s: float | None = None,
        seed: int | None = None,
        t0: float = 0.0,
        resume: dict[str, dict[str, Any]] | None = None,
        plant_step_s: float = 0.01,
        lag_warn_s: float = 0.02,
        max_commands: int = 500,
        max_horizon_s: float = 120.0,
        max_queued: int = 20_000,
        warmup_s: float = 2.0,
    ) -> None:
        self.scenario = sc = scenario
        m = sc.method
        self.log = log
        self.emulate = emulate
        self.console_ids = sc.console_ids
        self.arbiter = ArbiterMode(m.arbiter)
        self.node = build_node(sc, lease_s=lease_s)
        resume = resume or {}
        self.remotes = {
            g: build_remote(sc, g, q0=resume.get(g, {}).get("q"), t0=t0) for g in sc.object_ids
        }
        self.parties: dict[str, Party] = {NODE_ID: self.node, **self.remotes}
        self.links = LinkTable.from_config(
            sc.link_config(), seed=sc.seed if seed is None else seed, t0_s=t0
        )
        self.events: PartyEvents[_Delivery | _PlantStep] = PartyEvents(self.parties, t0)
        self.t0 = t0
        self.plant_step_s = plant_step_s
        self.max_commands = max_commands
        self.max_horizon_s = max_horizon_s
        self.max_queued = max_queued
        self.lag_warn_s = lag_warn_s
        self.lag = LagStats()
        self.roles: dict[str, GroupRoles] = {}
        self.latch = EstopLatch()
        self.failure: Failure | None = None
        self.rights = Rights(
            self.node, self.remotes, self.links, emulate=emulate, arbiter=self.arbiter
        )
        self.counts: dict[str, int] = {"in": 0, "out": 0, "dropped": 0, "lost": 0, "emitted": 0}
        self.sockets = Sockets(log, self.counts, warmup_s)
        self._where = "pump"  # what the scheduler was doing (a failure says)
        self._node_log_seen = 0
        self._last_sample: dict[str, int] = {}
        # Deliveries of the node's group tables to each console still scheduled:
        # (console, id of the table) -> count (see connect).
        self._tables_in_flight: Counter[tuple[str, int]] = Counter()
        self._lag_logged = -math.inf
        for pid in self.parties:
            self.events.arm(pid)
        self.events.schedule(t0 + plant_step_s, _PlantStep())

    # -- scheduling ---------------------------------------------------------------------
    @property
    def estop(self) -> Estop | None:
        """The latched e-stop, or None."""
        return self.latch.latched

    @property
    def t(self) -> float:
        """The session time of the item being run, or of the last pump [s]."""
        return self.events.now

    @property
    def on_schedule(self) -> Callable[[float], None] | None:
        """The driver's wake-up, called with the due time of every item filed."""
        return self.events.on_schedule

    @on_schedule.setter
    def on_schedule(self, hook: Callable[[float], None] | None) -> None:
        self.events.on_schedule = hook

    def next_due(self) -> float:
        """Time of the earliest scheduled item [s] (inf if none)."""
        return self.events.next_time()

    def _transmit(self, src: str, dst: str, msg: BaseMessage, text: str, t: float) -> list[float]:
        times = [max(td, t) for td in self.links.transmit(src, dst, t)] if self.emulate else [t]
        if not times:
            self.counts["lost"] += 1
            self.log.append(
                t, "event", src=src, dst=dst, kind="lost", body={"kind": wire.kind_of(msg)}
            )
        if times and isinstance(msg, GroupTable) and dst in self.console_ids:
            self._tables_in_flight[(dst, id(msg))] += len(times)
        for td in times:
            self.events.schedule(td, _Delivery(src, dst, msg, text, t))
        return times

    # -- the pump ---------------------------------------------------------------------------
    def pump(self, now: float) -> int:
        """Process everything due at or before ``now`` [s]; returns how many items ran.

        An error that cannot be confined to one console's message stops the
        scheduler for good (:meth:`fail`): every arm holds, nothing runs any more.
        """
        if self.failure is not None:
            return 0
        self._where = "pump"
        n = 0
        try:
            n = self.events.run_due(now, lambda t_due, t, item: self._run_item(now, t_due, t, item))
            self._where = "session log"
            self.log.flush()
        except Exception as err:  # the scheduler must never die silently
            self.fail(err, self._where)
        return n

    def _run_item(
        self, now: float, t_due: float, t: float, item: _Delivery | _PlantStep | PartyTimer
    ) -> None:
        lag = now - t_due
        self.lag.add(t_due, lag, self.lag_warn_s)
        if lag > self.lag_warn_s and now - self._lag_logged > 1.0:
            self._lag_logged = now
            self.log.append(now, "event", kind="lag", body={"lag_s": lag, "due": t_due})
        if isinstance(item, _Delivery):
            self._where = f"delivery {item.src}->{item.dst} ({wire.kind_of(item.msg)})"
            self._deliver(item, t)
        elif isinstance(item, PartyTimer):
            self._where = f"timer of {item.party}"
            if self.events.fire(item, t_due):
                self._route(item.party, self.parties[item.party].on_timer(t), t)
                self.events.arm(item.party)
        else:
            self._where = "plant step"
            self.run_arms_to(t)
            self.events.schedule(t_due + self.plant_step_s, _PlantStep())

    def run_arms_to(self, t: float) -> None:
        """Step every arm to ``t`` and send what its remote site emits (samples, reports)."""
        for g, r in self.remotes.items():
            self._route(g, r.run_to(t), t)

    def fail(self, err: BaseException, where: str) -> Failure:
        """Stop scheduling for good: log why, hold every arm, tell every socket."""
        if self.failure is not None:
            return self.failure
        t = self.t
        tb = "".join(traceback.format_exception(err))
        self.failure = f = Failure(t, f"{type(err).__name__}: {err}", where, tb)
        held = []
        for g, r in self.remotes.items():
            try:
                r.estop(SERVER_ID, t)  # drops the queue; the arm holds where it is
            except Exception as e2:  # a broken arm model: latch and drop without stepping it
                r.estop_by = SERVER_ID
                tb += f"\nstepping {g} to hold it failed: {type(e2).__name__}: {e2}"
                try:
                    r.executor.hold(min(t, r.plant.tick * r.plant.config.dt))
                except Exception as e3:
                    tb += f"\ndropping the queue of {g} failed: {type(e3).__name__}: {e3}"
                    continue
            held.append(g)
        self.log.append(t, "event", src=SERVER_ID, kind="failure",
                        body={**f.as_dict(), "held": held, "traceback": tb})  # fmt: skip
        with contextlib.suppress(Exception):  # the log itself may be what failed
            self.log.flush()
        self.sockets.broadcast(self._failure_notice())
        return f

    def _failure_notice(self) -> dict[str, Any]:
        f = self.failure
        assert f is not None
        detail = EngineFailed(f).detail
        return {"type": "notice", "event": "failure", "by": SERVER_ID, "t": f.t, "detail": detail}

    def _check_alive(self) -> None:
        if self.failure is not None:
            raise EngineFailed(self.failure)

    def _deliver(self, d: _Delivery, t: float) -> None:
        if isinstance(d.msg, GroupTable) and d.dst in self.console_ids:
            key = (d.dst, id(d.msg))
            self._tables_in_flight[key] -= 1
            if self._tables_in_flight[key] <= 0:
                del self._tables_in_flight[key]
        if d.dst == NODE_ID and isinstance(d.msg, DelayEcho) and self.sockets.warming(d.msg):
            self.log.append(t, "event", src=d.src, dst=d.dst, kind="warmup_echo_discarded",
                            body={"probe_id": d.msg.probe_id, "t_send": d.msg.t_send})  # fmt: skip
            return
        if d.dst in self.parties:
            party = self.parties[d.dst]
            if d.dst == NODE_ID and self.estop is not None and isinstance(d.msg, OperationRequest):
                deny = Deny(
                    console_id=d.msg.console_id,
                    group_id=d.msg.group_id,
                    reason=DenyReason.ESTOPPED,
                    t_s=t,
                    detail=f"e-stop latched by {self.latch.describe()}; reset first",
                )
                self._route(NODE_ID, [(d.src, deny)], t)
                return
            try:
                outs = party.handle(d.msg, d.src, t)
            except MMTeleopError as err:
                if d.src not in self.console_ids:
                    raise
                # A console's message the party refuses on arrival: logged, nothing else.
                body = {"kind": wire.kind_of(d.msg), "detail": str(err)}
                self.log.append(
                    t, "event", src=d.src, dst=d.dst, kind="refused_on_arrival", body=body
                )
                return
            self._route(d.dst, outs, t)
            self.events.arm(d.dst)
            return
        self.sockets.deliver(d.src, d.dst, d.msg, d.text, d.t_sent, t)

    def _route(self, src: str, outs: list[tuple[str, BaseMessage]], t: float) -> None:
        """Send what a hosted party returned, over the emulated links."""
        cache: dict[int, str] = {}
        for dst, msg in outs:
            if dst not in self.parties and dst not in self.console_ids:
                continue
            key = id(msg)
            text = cache.get(key)
            if text is None:
                text = cache[key] = encode(msg)
            self.counts["emitted"] += 1
            if isinstance(msg, StateSample):
                if self._last_sample.get(src) != key:
                    self._last_sample[src] = key
                    self.log.append(t, "sample", src=src, kind=wire.kind_of(msg), body=text)
            else:
                self.log.append(t, "emit", src=src, dst=dst, kind=wire.kind_of(msg), body=text)
            self._transmit(src, dst, msg, text, t)
        if src == NODE_ID:
            self._tail_node_log(t)

    def _tail_node_log(self, t: float) -> None:
        for t, event, detail in self.node.log[self._node_log_seen :]:
            self.log.append(t, "event", src=NODE_ID, kind=event, body={"detail": detail})
            if event == "released":
                self.rights.note_released(detail.split()[0], t)
        self._node_log_seen = len(self.node.log)
        self.rights.note_table(self.node.table, t)

    # -- consoles -----------------------------------------------------------------------------
    def ingress(self, console: str, dst: str, msg: BaseMessage, now: float) -> float | None:
        """A checked message from ``console`` for ``dst`` at ``now``; returns the first due time.

        The caller has run :func:`mmteleop.server.live.guard.check`. The message is logged
        (committed) before this returns. Raises :class:`EngineFailed` once the
        scheduler has failed.
        """
        self.pump(now)
        self._check_alive()
        text = encode(msg)
        self.counts["in"] += 1
        self.log.append(now, "in", src=console, dst=dst, kind=wire.kind_of(msg), body=text)
        if isinstance(msg, GroupRoles):
            self.roles[msg.group_id] = msg
        elif isinstance(msg, Permission):  # checked: the system mode's primary issued it
            self.rights.note_permission(msg)
        times = self._transmit(console, dst, msg, text, now)
        self.pump(now)
        return min(times) if times else None

    def reject(self, who: str, now: float, code: str, detail: str,
               raw: dict[str, Any] | None = None) -> None:  # fmt: skip
        """Log refused input (committed with the next flush: a refusal acknowledges nothing).

        ``raw`` describes the refused input (an excerpt, its size and hash; see
        :func:`mmteleop.server.live.guard.log_reject`), or None.
        """
        self.counts["rejected"] = self.counts.get("rejected", 0) + 1
        self.log.append(now, "reject", src=who, kind=code,
                        body={"code": code, "detail": detail, **(raw or {})})  # fmt: skip

    def connect(self, console: str, sink: Sink, now: float) -> bool:
        """Register ``console``'s socket; returns True if it replaced an older one.

        The console is sent the current group table, unless the node is switching
        at this very moment or a copy the node sent it is still on its way (then the
        node's own table reaches it; a resend would take a draw of the link's seeded
        loss stream that the virtual runner, whose consoles are there from the start,
        never takes, and shift every later loss of that link). Echoes of the
        node's probes sent in the first ``warmup_s`` after a connect are discarded:
        a console that just (re)connected may still be busy, and a running-max
        estimate would keep that stall as link delay for the whole session.
        """
        replaced = self.sockets.attach(console, sink, now)
        if self.failure is not None:
            sink(json.dumps(self._failure_notice()))
            self.log.flush()
            return replaced
        table = self.node.table
        self.pump(now)
        current = self.node.table
        on_its_way = current is not None and (console, id(current)) in self._tables_in_flight
        if current is not None and current is table and not on_its_way:
            self._route(NODE_ID, [(console, current)], now)
        if self.estop is not None:
            sink(json.dumps(self.latch.notice()))
        self.pump(now)
        return replaced

    def disconnect(self, console: str, sink: Sink, now: float) -> None:
        """Forget ``console``'s socket (if it is still this one).

        A console that vanishes while it may command loses that permission at
        once: every arm drops its queued setpoints and holds (a local action: the
        server hosts the arms), and the node releases its grant (node-arbitrated
        groups). Reconnecting gets the group table again; the agent re-requests.
        """
        if not self.sockets.detach(console, sink, now):
            return
        if self.failure is None:
            self.pump(now)
            self._revoke(console, now)
        self.log.flush()

    def _revoke(self, console: str, now: float) -> None:
        dropped: dict[str, int] = {}
        for g, r in self.remotes.items():
            before = r.queued
            if console in r.permitted:
                self._route(g, r.revoke(console, now), now)
                dropped[g] = before - r.queued
        released = None
        table = self.node.table
        grp = table.group_of_console(console) if table is not None else None
        arb = self.node.arbiters.get(grp.group_id) if grp is not None else None
        if grp is not None and arb is not None and console in arb.holders:
            rel = Release(console_id=console, group_id=grp.group_id, t_s=now)
            self._route(NODE_ID, self.node.handle(rel, console, now), now)
            self.events.arm(NODE_ID)
            released = grp.group_id
        if dropped or released:
            self.log.append(now, "event", src=console, kind="vanished",
                            body={"dropped": dropped, "released": released})  # fmt: skip

    # -- the session's end ------------------------------------------------------------------
    def ended(self, now: float) -> bool:
        """Whether the session is past its scenario's ``duration_s`` (a repeating
        scenario never ends: ``Scenario.end_s``)."""
        return now >= self.scenario.end_s

    def ended_detail(self, now: float) -> str:
        return (
            f"the session ended at t = {self.scenario.duration_s:g} s (the scenario's "
            f"duration_s); it is {now:.3f} s: nothing can be commanded any more"
        )

    # -- safety -----------------------------------------------------------------------------------
    def press_estop(self, by: str, now: float, reason: str = "") -> Estop:
        """Latch ``by``'s own press on every arm; every console and viewer is told who pressed.

        A repeated press by the same party (a duplicated frame, a second click) changes
        nothing but is logged; the rules: :mod:`mmteleop.server.live.estop`.
        """
        self.pump(now)
        estop = self.latch.press(by, now, reason)
        if self.failure is None:  # after a failure the arms already hold and are not stepped
            for g, r in self.remotes.items():
                self._route(g, r.estop(by, now), now)
        self.log.append(now, "event", src=by, kind="estop",
                        body={"reason": reason, "latched_by": self.latch.pressers[0],
                              "standing": self.latch.pressers})  # fmt: skip
        self.pump(now)
        self.sockets.broadcast(self.latch.notice())
        return estop

    def restore_estop(self, events: list[tuple[str, str, float, dict[str, Any]]],
                      now: float) -> None:  # fmt: skip
        """On resume: the presses standing in the log latch again, and every arm holds."""
        self.latch.replay(events)
        if self.latch.latched is None:
            return
        for g, r in self.remotes.items():
            self._route(g, r.estop(self.latch.pressers[0], now), now)
        self.log.append(now, "event", src=SERVER_ID, kind="estop_restored",
                        body={"standing": self.latch.pressers})  # fmt: skip

    def reset(self, by: str, now: float, *, supervisor: bool = False) -> list[Estop]:
        """Clear ``by``'s own e-stop press (a supervisor's clears all); the presses cleared.

        A console without a standing press of its own may not reset
        (:class:`~mmteleop.server.live.estop.ResetRefused`, 403); with no press standing,
        :class:`~mmteleop.server.live.estop.NothingLatched` (409). The arms stay stopped while
        any press stands; once none does they keep holding, and motion restarts only
        with new commands under a new grant.
        """
        self._check_alive()
        self.pump(now)
        self._check_alive()
        cleared = self.latch.reset(by, supervisor=supervisor)
        standing = self.latch.pressers
        if not standing:
            for r in self.remotes.values():
                r.reset()
        names = ", ".join(e.by for e in cleared)
        self.log.append(now, "event", src=by, kind="reset",
                        body={"estop_by": cleared[0].by, "cleared": [e.by for e in cleared],
                              "standing": standing})  # fmt: skip
        self.log.flush()
        still = f"; still pressed by {self.latch.describe()}" if standing else "; released"
        self.sockets.broadcast(
            {
                "type": "notice",
                "event": "reset",
                "by": by,
                "t": now,
                "cleared": [e.by for e in cleared],
                "pressers": standing,
                "detail": f"e-stop press of {names} cleared by {by}{still}",
            }
        )
        return cleared
