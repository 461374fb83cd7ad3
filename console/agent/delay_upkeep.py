"""A console's delay upkeep: what it measures of its links, and the bounds it draws.

The console probes the other consoles and the objects (five times faster until
every link has answered enough for the margin rule), measures the downlink
passively from the state samples, takes late answers of the arm as uplink samples,
and reports its row ``T_i`` to the node (docs/method.md, "Delays", Eqs. 13-16).
From the matrix it draws the bounds the timing rules need (:mod:`mmteleop.console.rules.threshold`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from mmteleop.console.agent.settings import AgentSettings
from mmteleop.console.rules.threshold import MIN_CHANGES, delay_bound, threshold_floor
from mmteleop.delays import DelayMatrix
from mmteleop.estimators import DelayEstimator
from mmteleop.messages import DelayEcho, DelayProbe, DelayRow, StateSample
from mmteleop.method import ThresholdRule
from mmteleop.parties import Outgoing
from mmteleop.probes import DelayProber


class DelayUpkeep:
    """Console ``me``'s delay matrix, its probes and its row reports."""

    def __init__(
        self,
        me: str,
        consoles: Sequence[str],
        objects: Sequence[str],
        node_id: str,
        settings: AgentSettings,
        estimator: Callable[[], DelayEstimator],
    ) -> None:
        self.me = me
        self._consoles = tuple(consoles)
        self._objects = tuple(objects)
        self._node_id = node_id
        self._settings = settings
        self.matrix = DelayMatrix(self._consoles, list(self._objects), node_id, estimator=estimator)
        peers = [c for c in self._consoles if c != me] + list(self._objects)
        self.prober = DelayProber(
            me, peers, settings.probe_period_s, warmup_answers=MIN_CHANGES + 1
        )
        self._next_row = 0.0
        self._next_passive: dict[str, float] = {}
        # bound() by destination, with the matrix revision it was derived at (it is
        # asked many times per plan and fusion while no sample comes in).
        self._bounds: dict[str, tuple[int, float | None]] = {}

    # -- measuring ------------------------------------------------------------------------
    def on_probe(self, msg: DelayProbe, src: str, now: float) -> Outgoing:
        """A peer's probe: one sample of its link to this console, and the echo."""
        self.matrix.observe(src, self.me, msg.t_send, now, now)
        return (src, DelayEcho.answer(msg, t_recv=now, t_reply=now))

    def on_echo(self, msg: DelayEcho, src: str, now: float) -> None:
        """The echo of one of this console's probes (a round trip)."""
        result = self.prober.on_echo(src, msg.probe_id, msg.t_recv, now, msg.t_reply)
        if result is not None:
            self.matrix.observe_probe(result, now)

    def on_sample(self, s: StateSample, now: float) -> None:
        """A state sample: a passive downlink sample, every ``passive_delay_s``."""
        if now >= self._next_passive.get(s.object_id, 0.0):
            self._next_passive[s.object_id] = now + self._settings.passive_delay_s
            self.matrix.observe(s.object_id, self.me, s.t_m, now, now)

    def on_late(self, obj: str, t_arrived: float, sent_at: float, now: float) -> None:
        """A setpoint sent at ``sent_at`` reached ``obj`` late, at ``t_arrived``: an
        uplink sample the probes missed. It raises the estimate (and so ``tau_T``) as
        a probe would (Eqs. 13, 16), and it is the freshest sample of the link's drift."""
        self.matrix.observe_delay(self.me, obj, max(0.0, t_arrived - sent_at), now, sent_at=sent_at)

    def poll(self, now: float) -> list[Outgoing]:
        """The probes due now, then the row report if due."""
        out: list[Outgoing] = []
        for probe in self.prober.poll(now):
            msg = DelayProbe(
                sender=self.me, receiver=probe.dst, probe_id=probe.probe_id, t_send=probe.t_send_s
            )
            out.append((probe.dst, msg))
        if now >= self._next_row:
            self._next_row = now + self._settings.row_period_s
            out.append((self._node_id, self.row(now)))
        return out

    @property
    def next_due(self) -> float:
        """When the next probe or row report is due."""
        return min(self.prober.next_due_s, self._next_row)

    def row(self, now: float) -> DelayRow:
        """This console's row ``T_i`` of the delay matrix."""
        d, me = self.matrix, self.me
        to_c = {k: v for k in self._consoles if k != me and (v := d.get(me, k)) is not None}
        to_o = {g: v for g in self._objects if (v := d.get(me, g)) is not None}
        from_o = {g: v for g in self._objects if (v := d.get(g, me)) is not None}
        return DelayRow(
            console_id=me,
            t_m=now,
            to_consoles=to_c,
            to_objects=to_o,
            from_objects=from_o,
            to_node=d.get(me, self._node_id),
        )

    # -- bounds ---------------------------------------------------------------------------
    def estimate(self, dst: str) -> float | None:
        """The estimate of this console's delay to ``dst`` [s] (``None``: not measured)."""
        return self.matrix.get(self.me, dst)

    def bound(self, dst: str) -> float | None:
        """An upper bound of this console's delay to ``dst`` [s]: the estimate under the
        paper's rule, :func:`~mmteleop.console.rules.threshold.delay_bound` under the margin rule
        (``None``: not measured, or too few changes seen to bound it yet)."""
        d = self.matrix
        known = self._bounds.get(dst)
        if known is not None and known[0] == d.revision:
            return known[1]
        rev = d.revision
        est = d.get(self.me, dst)
        if est is None or self._settings.threshold is ThresholdRule.PAPER:
            out = est
        elif d.drift_samples(self.me, dst) < MIN_CHANGES:
            out = None
        else:
            out = delay_bound(est, d.recent(self.me, dst), d.drift(self.me, dst))
        if d.revision == rev:  # reading it changed nothing
            self._bounds[dst] = (rev, out)
        return out

    def floor(self, obj: str, tau_u: float) -> float | None:
        """The threshold rule's lowest ``tau_T`` for the uplink to ``obj`` [s] (``None``:
        the margin rule has too few changes of that link to bound it yet)."""
        d, rule = self.matrix, self._settings.threshold
        if rule is ThresholdRule.MARGIN and d.drift_samples(self.me, obj) < MIN_CHANGES:
            return None
        return threshold_floor(rule, tau_u, d.recent(self.me, obj), d.drift(self.me, obj))
