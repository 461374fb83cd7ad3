"""Delay maintenance (METHOD §3, §5.1; the paper's Eqs. 4-9 and 13-16).

Theory of operation
-------------------
A party probes its peers periodically (:class:`DelayProber`): each probe carries
its send stamp ``t_send``; the peer stamps its receive time (and, optionally, its
reply time) and echoes it back. The one-way delay is ``dt = t_recv - t_send``,
less the receiver-minus-sender clock offset when one is known
(:func:`one_way_delay`). With a reply stamp the echo also gives the return leg
and an NTP exchange for :mod:`mmteleop.timesync`.

Each sample updates the estimate of its directed pair through a policy
(:class:`DelayEstimator`, :mod:`mmteleop.estimators`): :class:`RunningMax` (the
paper's rule, Eq. 13) or :class:`SlidingWindowMax`. Probing lives in
:mod:`mmteleop.probes`; both modules are re-exported here.

:class:`DelayMatrix` keeps one party's view, named as in METHOD §3:
``T_c[i][k]`` console i -> console k, ``T_u[i][j]`` console i -> object j,
``T_d[i][j]`` object j -> console i, ``T'_u[i]`` console i -> node and
``T'_d[i]`` node i -> console (the ``tau_i`` of Eq. 13), plus node <-> object.
A console's own row ``T_i = [T_c^i, T_u^i, tau_i]`` (Eq. 14) is a
:class:`ConsoleRow`.

Times passed as ``now`` must not go backwards. Everything here is sans-IO.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from types import MappingProxyType
from typing import Any

from mmteleop.checks import finite
from mmteleop.errors import ConfigError, ProtocolError
from mmteleop.estimators import (
    DelayEstimator,
    RunningMax,
    one_way_delay,
)
from mmteleop.probes import ProbeResult

__all__ = ["ConsoleRow", "DelayKind", "DelayMatrix", "DelayStat"]


class DelayKind(StrEnum):
    """Which matrix of METHOD §3 a directed pair belongs to."""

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


DRIFT_WINDOW_S = 300.0
"""How long a change of a link's delay counts towards :meth:`DelayMatrix.drift` [s]."""
RECENT_S = 30.0
"""How far back from the freshest sample :meth:`DelayMatrix.recent` looks [s]."""


class _Pair:
    def __init__(self, kind: DelayKind, estimator: DelayEstimator, mean_samples: int) -> None:
        self.kind = kind
        self.estimator = estimator
        self.recent: deque[float] = deque(maxlen=mean_samples)
        self.samples = 0
        self.clamped = 0
        # Samples in the order they were learned: when (t_known), and the freshest one
        # known by then (the largest send time so far, and its delay); squared changes
        # of the delay over one information age (t_known, change^2) with their sum.
        self._known_t: list[float] = []
        self._fresh: list[tuple[float, float]] = []  # (t_sent, delay) of the freshest
        self.changes: deque[tuple[float, float]] = deque()
        self._sum_sq = 0.0
        self._by_sent: list[tuple[float, float]] = []  # (t_sent, delay), sorted

    def record(self, delay_s: float, now: float, sent_at: float) -> None:
        # A sender at ``sent_at`` relied on the freshest sample it knew then; this one
        # shows what that sample was short by.
        i = bisect.bisect_right(self._known_t, sent_at) - 1
        if i >= 0:
            change = delay_s - self._fresh[i][1]
            self.changes.append((now, change * change))
            self._sum_sq += change * change
        last = self._fresh[-1] if self._fresh else None
        by_sent = self._by_sent
        bisect.insort(by_sent, (sent_at, delay_s))
        if len(by_sent) > 256:
            del by_sent[: bisect.bisect_left(by_sent, (by_sent[-1][0] - RECENT_S, -math.inf))]
        self._known_t.append(now)
        self._fresh.append((sent_at, delay_s) if last is None or sent_at >= last[0] else last)
        self._evict(now)
        if len(self._known_t) > 1024:
            cut = bisect.bisect_left(self._known_t, now - 2 * DRIFT_WINDOW_S)
            if cut:
                del self._known_t[:cut]
                del self._fresh[:cut]

    def _evict(self, now: float) -> None:
        horizon = now - DRIFT_WINDOW_S
        while self.changes and self.changes[0][0] < horizon:
            self._sum_sq -= self.changes.popleft()[1]

    def drift(self, now: float | None) -> float:
        if now is not None:
            self._evict(now)
        n = len(self.changes)
        return math.sqrt(max(0.0, self._sum_sq) / n) if n else 0.0

    def freshest(self) -> float | None:
        return self._fresh[-1][1] if self._fresh else None

    def recent_max(self) -> float | None:
        by_sent = self._by_sent
        if not by_sent:
            return None
        start = bisect.bisect_left(by_sent, (by_sent[-1][0] - RECENT_S, -math.inf))
        return max(d for _, d in by_sent[start:])


_STATISTICS = ("estimate", "mean", "last")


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
        self._now = now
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
        pair = self._pairs.get((src, dst))
        if pair is None:
            pair = self._pairs[(src, dst)] = _Pair(kind, self._estimator(), self._mean_samples)
        if delay_s < 0:
            pair.clamped += 1
            delay_s = 0.0
        pair.samples += 1
        pair.recent.append(delay_s)
        estimate = pair.estimator.update(delay_s, now)
        if sent_at is not None:
            pair.record(delay_s, now, sent_at)
        return estimate

    def drift(self, src: str, dst: str, now: float | None = None) -> float:
        """The typical change of the delay of ``src -> dst`` over one information age
        [s]: the root mean square over the last :data:`DRIFT_WINDOW_S` seconds (0
        before two samples with known send times).

        A sample is learned some time after its message was sent (a probe's forward
        leg, one round trip later): a sender relying on its freshest sample is short
        by the change of the delay since. For each sample with a known send time the
        change is its delay minus that of the freshest sample known when it was sent.
        A drifting link (a random walk) changes by its drift over that age; a link
        whose delays are drawn independently by about its spread.
        """
        pair = self._pair(src, dst)
        if pair is None:
            return 0.0
        if now is not None:
            now = self._tick(now)
        return pair.drift(now)

    def drift_samples(self, src: str, dst: str) -> int:
        """How many changes :meth:`drift` rests on (those of its window)."""
        pair = self._pair(src, dst)
        return 0 if pair is None else len(pair.changes)

    def freshest(self, src: str, dst: str) -> float | None:
        """The delay of the most recently *sent* message of ``src -> dst`` whose delay is
        known [s] (``None``: none with a known send time)."""
        pair = self._pair(src, dst)
        return None if pair is None else pair.freshest()

    def recent(self, src: str, dst: str) -> float | None:
        """The largest delay of ``src -> dst`` among the messages sent within
        :data:`RECENT_S` before the freshest known one [s] (``None``: no sample with a
        known send time). Steadier than the freshest sample alone, and as fresh."""
        pair = self._pair(src, dst)
        return None if pair is None else pair.recent_max()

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
