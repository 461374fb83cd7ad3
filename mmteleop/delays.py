"""One party's view of the link delays (Eqs. 4-9, 13-16; docs/method.md, "Delays").

:class:`DelayMatrix` keeps, per directed pair, the estimate of its policy
(:mod:`mmteleop.estimators`: :class:`~mmteleop.estimators.RunningMax`, Eq. 13, or
a sliding-window maximum) and the drift statistics of :mod:`mmteleop.delay_drift`.
The matrices are named as in Eqs. 4-9: ``T_c[i][k]`` console i -> console k,
``T_u[i][j]`` console i -> object j, ``T_d[i][j]`` object j -> console i,
``T'_u[i]`` console i -> node and ``T'_d[i]`` node -> console i (the ``tau_i`` of
Eq. 13), plus node <-> object. A console's own row ``T_i = [T_c^i, T_u^i, tau_i]``
(Eq. 14) is a :class:`ConsoleRow`. Probing is :mod:`mmteleop.probes`.

Times passed as ``now`` must not go backwards. Everything here is sans-IO.

**A held burst is not a delay** (docs/method.md, "Real links"). A link that goes dark
and then delivers what it held (TCP after an outage) hands over messages sent up to
the whole outage ago; read as delays, one such burst would stay in a running maximum
(Eq. 13) for the rest of the session. So, per pair, a sample whose message arrived
(send time plus delay) more than :data:`DARK_GAP_S` after the previous arrival marks
the pair as having been dark: every sample of a message sent before that arrival
minus the smallest delay the pair has shown was in flight through the dark spell,
and is counted as ``held`` instead of entering the estimate. Samples without a send
time cannot be placed and are taken as they come.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from types import MappingProxyType
from typing import Any, Protocol

from mmteleop.checks import finite
from mmteleop.delay_drift import DriftHistory
from mmteleop.errors import ConfigError, ProtocolError
from mmteleop.estimators import (
    DelayEstimator,
    RunningMax,
    one_way_delay,
)
from mmteleop.probes import ProbeResult

__all__ = ["DARK_GAP_S", "ConsoleRow", "DelayKind", "DelayMatrix", "DelayStat", "DelayView"]

DARK_GAP_S = 5.0
"""[s] a pair with no arrival for this long was dark (probes come every second and
state samples faster; five losses in a row at 20 % loss happen once in 3 000)."""


class DelayKind(StrEnum):
    """Which matrix of Eqs. 4-9 a directed pair belongs to."""

    CONSOLE_CONSOLE = "T_c"
    """Console i -> console k."""
    UPLINK = "T_u"
    """Console i -> object j."""
    DOWNLINK = "T_d"
    """Object j -> console i (indexed ``[i][j]``)."""
    CONSOLE_NODE = "T'_u"
    """Console i -> node."""
    NODE_CONSOLE = "T'_d"
    """Node -> console i (``tau_i`` of Eq. 13)."""
    NODE_OBJECT = "node->object"
    """Node -> object j."""
    OBJECT_NODE = "object->node"
    """Object j -> node."""


@dataclass(frozen=True)
class DelayStat:
    """What a :class:`DelayMatrix` knows about one directed pair."""

    src: str
    dst: str
    kind: DelayKind
    estimate_s: float
    """The policy's estimate [s]."""
    last_s: float
    """The latest sample [s]."""
    mean_s: float
    """Mean of the recent samples [s] (for reports)."""
    samples: int
    """Samples recorded, in all."""
    clamped: int
    """Slightly negative samples read as 0 (a sign of clock-offset error)."""


@dataclass(frozen=True)
class ConsoleRow:
    """Console i's row ``T_i = [T_c^i, T_u^i, tau_i]`` (Eq. 14); ``None`` = not measured."""

    console: str
    consoles_s: Mapping[str, float | None]
    """``T_c^i``: delay to every console [s], 0 to itself."""
    objects_s: Mapping[str, float | None]
    """``T_u^i``: uplink delay to every object [s]."""
    node_s: float | None
    """``tau_i``: node -> console delay [s]."""

    def as_list(self) -> list[float | None]:
        """The row in the order of Eq. 14: consoles, objects, then ``tau_i``."""
        return [*self.consoles_s.values(), *self.objects_s.values(), self.node_s]


class _Pair:
    def __init__(self, kind: DelayKind, estimator: DelayEstimator, mean_samples: int) -> None:
        self.kind = kind
        self.estimator = estimator
        self.recent: deque[float] = deque(maxlen=mean_samples)
        self.samples = 0
        self.clamped = 0
        self.history = DriftHistory()
        self.last_arrival = -math.inf  # [s] latest send time + delay of a sample
        self.min_s = math.inf  # [s] the smallest delay seen
        self.held_before = -math.inf  # [s] messages sent before this went through a dark spell
        self.held = 0  # samples not taken: held through a dark spell


_STATISTICS = ("estimate", "mean", "last")


class DelayView(Protocol):
    """What a reader of a :class:`DelayMatrix` may do: read, never observe (the view
    a console agent gives its UI and the runtimes)."""

    def stat(self, src: str, dst: str, now: float | None = None) -> DelayStat | None: ...

    def get(self, src: str, dst: str, now: float | None = None) -> float | None: ...

    def console_row(self, console: str, now: float | None = None) -> ConsoleRow: ...


class DelayMatrix:
    """One party's view of the delays between consoles, objects and the node.

    Args:
        consoles: console ids, in the order of Eq. 14.
        objects: object ids.
        node: the mediation node's id.
        estimator: makes one estimator per pair (default :class:`RunningMax`).
        mean_samples: how many recent samples the reported mean uses.
        negative_tolerance_s: samples in ``[-tolerance, 0)`` (clock-offset error)
            are read as 0 and counted; more negative ones are refused.
    """

    def __init__(
        self,
        consoles: Sequence[str],
        objects: Sequence[str],
        node: str = "S",
        *,
        estimator: Callable[[], DelayEstimator] = RunningMax,
        mean_samples: int = 32,
        negative_tolerance_s: float = 0.05,
    ) -> None:
        names = [*consoles, *objects, node]
        for name in names:
            if not isinstance(name, str) or not name:
                raise ConfigError(f"party ids must be non-empty strings, got {name!r}")
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ConfigError(f"party ids must be unique across consoles, objects, node: {dupes}")
        if isinstance(mean_samples, bool) or not isinstance(mean_samples, int) or mean_samples < 1:
            raise ConfigError(f"mean_samples must be an integer >= 1, got {mean_samples!r}")
        if not math.isfinite(negative_tolerance_s) or negative_tolerance_s < 0:
            raise ConfigError(f"negative_tolerance_s must be >= 0, got {negative_tolerance_s!r}")
        self.consoles = tuple(consoles)
        self.objects = tuple(objects)
        self.node = node
        self._estimator = estimator
        self._mean_samples = mean_samples
        self._tolerance_s = float(negative_tolerance_s)
        self._pairs: dict[tuple[str, str], _Pair] = {}
        self._kinds: dict[tuple[str, str], DelayKind] = {}  # memo of kind()
        self._now: float | None = None
        # Moves on with every change of what the matrix answers (a sample, the time,
        # a drift window moved): a reader may keep what it derived while it stands.
        self.revision = 0

    def _role(self, party: str) -> str:
        if party in self.consoles:
            return "console"
        if party in self.objects:
            return "object"
        if party == self.node:
            return "node"
        known = ", ".join([*self.consoles, *self.objects, self.node])
        raise ProtocolError(f"unknown party {party!r}; known parties: {known}")

    def kind(self, src: str, dst: str) -> DelayKind:
        """Which matrix ``src -> dst`` belongs to.

        Raises:
            ProtocolError: unknown party, a party to itself, or object -> object.
        """
        known = self._kinds.get((src, dst))
        if known is not None:
            return known
        roles = (self._role(src), self._role(dst))
        if src == dst:
            raise ProtocolError(f"no delay from {src!r} to itself")
        table = {
            ("console", "console"): DelayKind.CONSOLE_CONSOLE,
            ("console", "object"): DelayKind.UPLINK,
            ("object", "console"): DelayKind.DOWNLINK,
            ("console", "node"): DelayKind.CONSOLE_NODE,
            ("node", "console"): DelayKind.NODE_CONSOLE,
            ("node", "object"): DelayKind.NODE_OBJECT,
            ("object", "node"): DelayKind.OBJECT_NODE,
        }
        if roles not in table:
            raise ProtocolError(f"no delay is kept from {roles[0]} {src!r} to {roles[1]} {dst!r}")
        self._kinds[(src, dst)] = table[roles]
        return table[roles]

    def _tick(self, now: float) -> float:
        now = finite(now, "now", ProtocolError)
        if self._now is not None and now < self._now:
            raise ProtocolError(f"time went backwards: now={now!r} s after {self._now!r} s")
        if now != self._now:
            self._now = now
            self.revision += 1
        return now

    def observe_delay(
        self, src: str, dst: str, delay_s: float, now: float, *, sent_at: float | None = None
    ) -> float:
        """Record a measured one-way delay [s] of ``src -> dst``; return the new estimate.

        Args:
            sent_at: when the measured message was sent [s], if known; then the sample
                also tells how fast the delay drifts (:meth:`drift`, :meth:`freshest`).

        Raises:
            ProtocolError: bad pair, ``now`` going backwards, or a delay more
                negative than the tolerance. A refused sample changes nothing.
        """
        kind = self.kind(src, dst)
        delay_s = finite(delay_s, "delay_s", ProtocolError)
        if delay_s < -self._tolerance_s:
            raise ProtocolError(
                f"delay sample {src}->{dst} is {delay_s!r} s, below -{self._tolerance_s!r} s: "
                "the clocks are not in sync; pass a clock-offset estimate"
            )
        now = self._tick(now)
        self.revision += 1
        pair = self._pairs.get((src, dst))
        if pair is None:
            pair = self._pairs[(src, dst)] = _Pair(kind, self._estimator(), self._mean_samples)
        if delay_s < 0:
            pair.clamped += 1
            delay_s = 0.0
        if sent_at is not None and self._held(pair, delay_s, sent_at):
            estimate = pair.estimator.estimate(now)
            return delay_s if estimate is None else estimate
        pair.samples += 1
        pair.recent.append(delay_s)
        estimate = pair.estimator.update(delay_s, now)
        if sent_at is not None:
            pair.history.record(delay_s, now, sent_at)
        return estimate

    @staticmethod
    def _held(pair: _Pair, delay_s: float, sent_at: float) -> bool:
        """Whether the sample's message was held through a dark spell (module docstring)."""
        arrival = sent_at + delay_s
        if arrival - pair.last_arrival > DARK_GAP_S and math.isfinite(pair.min_s):
            pair.held_before = max(pair.held_before, arrival - pair.min_s)
        pair.last_arrival = max(pair.last_arrival, arrival)
        if sent_at < pair.held_before - 1e-9:
            pair.held += 1
            return True
        pair.min_s = min(pair.min_s, delay_s)
        return False

    def held(self, src: str, dst: str) -> int:
        """Samples of ``src -> dst`` not taken: held through a dark spell."""
        pair = self._pair(src, dst)
        return 0 if pair is None else pair.held

    def drift(self, src: str, dst: str, now: float | None = None) -> float:
        """The typical change of the delay of ``src -> dst`` over one information age
        [s]: the root mean square over the last
        :data:`~mmteleop.delay_drift.DRIFT_WINDOW_S` seconds (0 before two samples with
        known send times; :class:`~mmteleop.delay_drift.DriftHistory` says how).
        """
        pair = self._pair(src, dst)
        if pair is None:
            return 0.0
        if now is not None:
            now = self._tick(now)
            self.revision += 1  # the drift window may have moved
        return pair.history.drift(now)

    def drift_samples(self, src: str, dst: str) -> int:
        """How many changes :meth:`drift` rests on (those of its window)."""
        pair = self._pair(src, dst)
        return 0 if pair is None else pair.history.changes()

    def freshest(self, src: str, dst: str) -> float | None:
        """The delay of the most recently *sent* message of ``src -> dst`` whose delay is
        known [s] (``None``: none with a known send time)."""
        pair = self._pair(src, dst)
        return None if pair is None else pair.history.freshest()

    def recent(self, src: str, dst: str) -> float | None:
        """The largest delay of ``src -> dst`` among the messages sent within
        :data:`~mmteleop.delay_drift.RECENT_S` before the freshest known one [s]
        (``None``: no sample with a known send time). Steadier than the freshest sample
        alone, and as fresh."""
        pair = self._pair(src, dst)
        return None if pair is None else pair.history.recent_max()

    def _pair(self, src: str, dst: str) -> _Pair | None:
        self.kind(src, dst)
        return self._pairs.get((src, dst))

    def observe(
        self,
        src: str,
        dst: str,
        t_send_s: float,
        t_recv_s: float,
        now: float,
        offset_s: float = 0.0,
    ) -> float:
        """Record a probe stamped ``t_send_s`` by ``src`` and ``t_recv_s`` by ``dst``.

        Args:
            offset_s: ``dst``'s clock minus ``src``'s clock [s], if known.
        """
        delay = one_way_delay(t_send_s, t_recv_s, offset_s)
        # The send stamp is on src's clock; in the receiver's base it is t_send + offset.
        return self.observe_delay(src, dst, delay, now, sent_at=t_send_s + offset_s)

    def observe_probe(self, result: ProbeResult, now: float, offset_s: float = 0.0) -> None:
        """Record both legs of an answered probe (the return leg if it was stamped).

        Args:
            offset_s: the peer's clock minus the prober's clock [s], if known.
        """
        self.observe_delay(
            result.src, result.dst, result.forward_s(offset_s), now, sent_at=result.t_send_s
        )
        back = result.backward_s(offset_s)
        if back is not None:
            # The reply was stamped on the peer's clock; the prober's time base is
            # the one its estimates are kept in.
            sent = None if result.t_remote_reply_s is None else result.t_remote_reply_s - offset_s
            self.observe_delay(result.dst, result.src, back, now, sent_at=sent)

    def _estimate(self, src: str, dst: str, now: float | None) -> tuple[_Pair, float] | None:
        """The pair ``src -> dst`` and its estimate at ``now``; ``None`` before a sample."""
        self.kind(src, dst)
        pair = self._pairs.get((src, dst))
        if pair is None:
            return None
        if now is not None:
            self._tick(now)
        estimate = pair.estimator.estimate(self._now)
        if estimate is None:  # cannot happen once a sample is in
            raise ProtocolError(f"estimator of {src}->{dst} lost its estimate")
        return pair, estimate

    def stat(self, src: str, dst: str, now: float | None = None) -> DelayStat | None:
        """Everything known about ``src -> dst``, or ``None`` before its first sample."""
        known = self._estimate(src, dst, now)
        if known is None:
            return None
        pair, estimate = known
        return DelayStat(
            src=src,
            dst=dst,
            kind=pair.kind,
            estimate_s=estimate,
            last_s=pair.recent[-1],
            mean_s=math.fsum(pair.recent) / len(pair.recent),
            samples=pair.samples,
            clamped=pair.clamped,
        )

    def get(self, src: str, dst: str, now: float | None = None) -> float | None:
        """The delay estimate [s] of ``src -> dst`` at ``now``, ``None`` if never measured
        (the estimate alone: cheaper than :meth:`stat`, asked on every plan and fusion)."""
        known = self._estimate(src, dst, now)
        return None if known is None else known[1]

    def require(self, src: str, dst: str, now: float | None = None) -> float:
        """Like :meth:`get`, but an unmeasured pair raises :class:`ProtocolError`."""
        value = self.get(src, dst, now)
        if value is None:
            measured = ", ".join(f"{s}->{d}" for s, d in self._pairs) or "none"
            raise ProtocolError(f"no delay measured yet for {src}->{dst}; measured: {measured}")
        return value

    def to_dict(self, now: float | None = None, statistic: str = "estimate") -> dict[str, Any]:
        """Measured pairs as nested dicts keyed by :class:`DelayKind` value.

        ``T_c``, ``T_u`` and ``T_d`` map ``[console][console or object]`` to a
        delay [s]; the other kinds map the console or object alone.

        Args:
            statistic: ``"estimate"``, ``"mean"`` or ``"last"``.
        """
        if statistic not in _STATISTICS:
            raise ConfigError(f"statistic={statistic!r}; choose one of {_STATISTICS}")
        if now is not None:
            self._tick(now)
        matrices: dict[DelayKind, dict[str, dict[str, float]]] = {
            k: {} for k in (DelayKind.CONSOLE_CONSOLE, DelayKind.UPLINK, DelayKind.DOWNLINK)
        }
        vectors: dict[DelayKind, dict[str, float]] = {k: {} for k in DelayKind if k not in matrices}
        for src, dst in self._pairs:
            stat = self.stat(src, dst)
            if stat is None:
                continue
            value = {"estimate": stat.estimate_s, "mean": stat.mean_s, "last": stat.last_s}
            v = value[statistic]
            if stat.kind is DelayKind.DOWNLINK:
                matrices[stat.kind].setdefault(dst, {})[src] = v
            elif stat.kind in matrices:
                matrices[stat.kind].setdefault(src, {})[dst] = v
            elif stat.kind in (DelayKind.NODE_CONSOLE, DelayKind.NODE_OBJECT):
                vectors[stat.kind][dst] = v
            else:
                vectors[stat.kind][src] = v
        out: dict[str, Any] = {}
        for kind in DelayKind:
            out[kind.value] = matrices[kind] if kind in matrices else vectors[kind]
        return out

    def console_row(self, console: str, now: float | None = None) -> ConsoleRow:
        """Console ``console``'s row ``T_i`` (Eq. 14)."""
        if self._role(console) != "console":
            raise ProtocolError(f"{console!r} is not a console; consoles: {self.consoles}")
        if now is not None:
            self._tick(now)
        peers = {k: 0.0 if k == console else self.get(console, k) for k in self.consoles}
        objects = {j: self.get(console, j) for j in self.objects}
        return ConsoleRow(
            console=console,
            consoles_s=MappingProxyType(peers),
            objects_s=MappingProxyType(objects),
            node_s=self.get(self.node, console),
        )
