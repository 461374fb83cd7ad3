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
(:class:`DelayEstimator`):

- :class:`RunningMax` is the paper's rule ``tau = max(tau, dt)`` (Eq. 13, 15, 16);
  it never recovers from a spike.
- :class:`SlidingWindowMax` is the maximum over the samples of the last
  ``window_s`` seconds; after a spike it comes back down.

:class:`DelayMatrix` keeps one party's view, named as in METHOD §3:
``T_c[i][k]`` console i -> console k, ``T_u[i][j]`` console i -> object j,
``T_d[i][j]`` object j -> console i, ``T'_u[i]`` console i -> node and
``T'_d[i]`` node i -> console (the ``tau_i`` of Eq. 13), plus node <-> object.
A console's own row ``T_i = [T_c^i, T_u^i, tau_i]`` (Eq. 14) is a
:class:`ConsoleRow`.

Times passed as ``now`` must not go backwards. Everything here is sans-IO.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from types import MappingProxyType
from typing import Any, NamedTuple, Protocol

from mmteleop.errors import ConfigError, ProtocolError
from mmteleop.timesync import SyncExchange


def _finite(value: float, name: str, error: type[Exception] = ProtocolError) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise error(f"{name} must be finite, got {value!r}")
    return value


def one_way_delay(t_send_s: float, t_recv_s: float, offset_s: float = 0.0) -> float:
    """One-way delay [s] from a send stamp and a receive stamp.

    Args:
        t_send_s: send time on the sender's clock [s].
        t_recv_s: receive time on the receiver's clock [s].
        offset_s: receiver clock minus sender clock [s] (0 if the clocks agree).

    Returns:
        ``t_recv_s - t_send_s - offset_s``; may be negative if ``offset_s`` is wrong.
    """
    return (
        _finite(t_recv_s, "t_recv_s")
        - _finite(t_send_s, "t_send_s")
        - _finite(offset_s, "offset_s")
    )


class DelayEstimator(Protocol):
    """A policy turning delay samples into a delay estimate."""

    def update(self, delay_s: float, now: float) -> float:
        """Add a sample ``delay_s`` >= 0 [s] observed at ``now`` [s]; return the estimate."""
        ...

    def estimate(self, now: float | None = None) -> float | None:
        """The estimate [s] at ``now`` (default: the last update), ``None`` before any sample."""
        ...


def _check_sample(delay_s: float, now: float) -> tuple[float, float]:
    delay_s = _finite(delay_s, "delay_s")
    if delay_s < 0:
        raise ProtocolError(f"delay sample {delay_s!r} s is negative; a delay is >= 0")
    return delay_s, _finite(now, "now")


class RunningMax:
    """The paper's rule ``tau = max(tau, dt)`` (Eq. 13).

    Args:
        initial_s: starting estimate [s], or ``None`` (no estimate until a sample).
    """

    def __init__(self, initial_s: float | None = None) -> None:
        if initial_s is not None and (not math.isfinite(initial_s) or initial_s < 0):
            raise ConfigError(f"initial_s must be a finite delay >= 0 or None, got {initial_s!r}")
        self._tau = initial_s

    def update(self, delay_s: float, now: float) -> float:
        """Add a sample; the estimate only ever grows."""
        delay_s, _ = _check_sample(delay_s, now)
        self._tau = delay_s if self._tau is None else max(self._tau, delay_s)
        return self._tau

    def estimate(self, now: float | None = None) -> float | None:
        """The largest sample so far [s] (``now`` is ignored)."""
        return self._tau


class SlidingWindowMax:
    """Maximum of the samples observed in ``[now - window_s, now]``.

    When no sample is that recent the latest one is kept, so a silent link keeps
    its last known delay rather than losing it.

    Args:
        window_s: window length [s], > 0.
    """

    def __init__(self, window_s: float) -> None:
        if not math.isfinite(window_s) or window_s <= 0:
            raise ConfigError(f"window_s must be a finite time > 0, got {window_s!r}")
        self.window_s = float(window_s)
        self._candidates: deque[tuple[float, float]] = deque()  # (time, delay), delays decreasing
        self._now: float | None = None

    def _advance(self, now: float) -> None:
        if self._now is not None and now < self._now:
            raise ProtocolError(f"time went backwards: asked at {now!r} s after {self._now!r} s")
        self._now = now

    def _evict(self) -> None:
        if self._now is None:
            return
        horizon = self._now - self.window_s
        while len(self._candidates) > 1 and self._candidates[0][0] < horizon:
            self._candidates.popleft()

    def update(self, delay_s: float, now: float) -> float:
        """Add a sample; older, smaller samples can no longer be the maximum."""
        delay_s, now = _check_sample(delay_s, now)
        self._advance(now)
        while self._candidates and self._candidates[-1][1] <= delay_s:
            self._candidates.pop()
        self._candidates.append((now, delay_s))
        self._evict()
        return self._candidates[0][1]

    def estimate(self, now: float | None = None) -> float | None:
        """The window maximum [s] at ``now`` (default: the last time seen)."""
        if now is not None:
            self._advance(_finite(now, "now"))
            self._evict()
        return self._candidates[0][1] if self._candidates else None


class EstimatorPolicy(StrEnum):
    """Names of the estimator policies, as used in scenario files."""

    RUNNING_MAX = "running_max"
    """:class:`RunningMax`, the paper's default."""
    SLIDING_WINDOW_MAX = "sliding_window_max"
    """:class:`SlidingWindowMax`, needs ``window_s``."""


def make_estimator(policy: str, window_s: float | None = None) -> Callable[[], DelayEstimator]:
    """A factory of estimators by policy name (for :class:`DelayMatrix`).

    Raises:
        ConfigError: unknown policy, or a window given to/missing from the wrong policy.
    """
    try:
        which = EstimatorPolicy(policy)
    except ValueError:
        choices = ", ".join(repr(p.value) for p in EstimatorPolicy)
        raise ConfigError(f"unknown delay estimator {policy!r}; choose one of {choices}") from None
    if which is EstimatorPolicy.RUNNING_MAX:
        if window_s is not None:
            raise ConfigError(f"'running_max' takes no window_s (got {window_s!r})")
        return RunningMax
    if window_s is None:
        raise ConfigError("'sliding_window_max' needs window_s [s]")
    width_s = float(window_s)
    SlidingWindowMax(width_s)  # validate now, not at first use
    return lambda: SlidingWindowMax(width_s)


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


class _Pair:
    def __init__(self, kind: DelayKind, estimator: DelayEstimator, mean_samples: int) -> None:
        self.kind = kind
        self.estimator = estimator
        self.recent: deque[float] = deque(maxlen=mean_samples)
        self.samples = 0
        self.clamped = 0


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
        now = _finite(now, "now")
        if self._now is not None and now < self._now:
            raise ProtocolError(f"time went backwards: now={now!r} s after {self._now!r} s")
        self._now = now
        return now

    def observe_delay(self, src: str, dst: str, delay_s: float, now: float) -> float:
        """Record a measured one-way delay [s] of ``src -> dst``; return the new estimate.

        Raises:
            ProtocolError: bad pair, ``now`` going backwards, or a delay more
                negative than the tolerance. A refused sample changes nothing.
        """
        kind = self.kind(src, dst)
        delay_s = _finite(delay_s, "delay_s")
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
        return pair.estimator.update(delay_s, now)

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
        return self.observe_delay(src, dst, one_way_delay(t_send_s, t_recv_s, offset_s), now)

    def observe_probe(self, result: ProbeResult, now: float, offset_s: float = 0.0) -> None:
        """Record both legs of an answered probe (the return leg if it was stamped).

        Args:
            offset_s: the peer's clock minus the prober's clock [s], if known.
        """
        self.observe_delay(result.src, result.dst, result.forward_s(offset_s), now)
        back = result.backward_s(offset_s)
        if back is not None:
            self.observe_delay(result.dst, result.src, back, now)

    def stat(self, src: str, dst: str, now: float | None = None) -> DelayStat | None:
        """Everything known about ``src -> dst``, or ``None`` before its first sample."""
        self.kind(src, dst)
        pair = self._pairs.get((src, dst))
        if pair is None:
            return None
        if now is not None:
            self._tick(now)
        estimate = pair.estimator.estimate(self._now)
        if estimate is None:  # cannot happen once a sample is in
            raise ProtocolError(f"estimator of {src}->{dst} lost its estimate")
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
        """The delay estimate [s] of ``src -> dst`` at ``now``, ``None`` if never measured."""
        self.kind(src, dst)
        pair = self._pairs.get((src, dst))
        if pair is None:
            return None
        if now is not None:
            self._tick(now)
        estimate = pair.estimator.estimate(self._now)
        if estimate is None:  # cannot happen once a sample is in
            raise ProtocolError(f"estimator of {src}->{dst} lost its estimate")
        return estimate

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


class Probe(NamedTuple):
    """A probe due to be sent (prober -> peer)."""

    dst: str
    probe_id: int
    t_send_s: float
    """Send stamp, prober's clock [s]."""


@dataclass(frozen=True)
class ProbeResult:
    """An answered probe: prober ``src`` -> peer ``dst`` -> back."""

    src: str
    dst: str
    probe_id: int
    t_send_s: float
    """Probe sent, prober's clock [s]."""
    t_remote_recv_s: float
    """Probe received, peer's clock [s]."""
    t_remote_reply_s: float | None
    """Echo sent, peer's clock [s], if the peer stamped it."""
    t_recv_s: float
    """Echo received, prober's clock [s]."""

    def forward_s(self, offset_s: float = 0.0) -> float:
        """Delay ``src -> dst`` [s]; ``offset_s`` is peer clock minus prober clock."""
        return one_way_delay(self.t_send_s, self.t_remote_recv_s, offset_s)

    def backward_s(self, offset_s: float = 0.0) -> float | None:
        """Delay ``dst -> src`` [s] if the reply was stamped; same ``offset_s``."""
        if self.t_remote_reply_s is None:
            return None
        return one_way_delay(self.t_remote_reply_s, self.t_recv_s, -offset_s)

    def exchange(self) -> SyncExchange | None:
        """The probe as a time-sync exchange (needs the reply stamp)."""
        if self.t_remote_reply_s is None:
            return None
        return SyncExchange(
            self.t_send_s, self.t_remote_recv_s, self.t_remote_reply_s, self.t_recv_s
        )


class DelayProber:
    """When to probe which peer, and matching of echoes to probes (sans-IO).

    Probes go to every peer at ``start_s``, ``start_s + period_s``, ...; a poll
    that comes late sends one round, stamped with the actual ``now``, and keeps
    the grid (no burst of missed rounds).

    Args:
        party: this party's id.
        peers: ids to probe, in order.
        period_s: time between rounds [s], > 0.
        start_s: time of the first round [s].
        timeout_s: unanswered probes older than this [s] are dropped as lost
            (``None``: kept until answered).
    """

    def __init__(
        self,
        party: str,
        peers: Sequence[str],
        period_s: float,
        start_s: float = 0.0,
        timeout_s: float | None = None,
    ) -> None:
        if not peers or len(set(peers)) != len(peers) or party in peers:
            raise ConfigError(
                f"peers must be distinct ids other than {party!r}, got {list(peers)!r}"
            )
        if not math.isfinite(period_s) or period_s <= 0:
            raise ConfigError(f"period_s must be a finite time > 0, got {period_s!r}")
        if timeout_s is not None and not timeout_s > 0:
            raise ConfigError(f"timeout_s must be > 0 or None, got {timeout_s!r}")
        self.party = party
        self.peers = tuple(peers)
        self.period_s = float(period_s)
        self.timeout_s = timeout_s
        self._next_due = _finite(start_s, "start_s", ConfigError)
        self._next_id = 0
        self._outstanding: dict[int, Probe] = {}
        self.answered = 0
        self.expired = 0
        self.stale_echoes = 0

    @property
    def next_due_s(self) -> float:
        """When the next round is due [s]."""
        return self._next_due

    @property
    def outstanding(self) -> int:
        """Probes sent and not yet answered or expired."""
        return len(self._outstanding)

    @property
    def sent(self) -> int:
        """Probes sent so far."""
        return self._next_id

    def poll(self, now: float) -> list[Probe]:
        """The probes to send at ``now`` [s] (empty if no round is due)."""
        now = _finite(now, "now")
        if self.timeout_s is not None:
            for pid, probe in list(self._outstanding.items()):
                if now - probe.t_send_s > self.timeout_s:
                    del self._outstanding[pid]
                    self.expired += 1
        if now < self._next_due:
            return []
        probes = []
        for peer in self.peers:
            probe = Probe(peer, self._next_id, now)
            self._next_id += 1
            self._outstanding[probe.probe_id] = probe
            probes.append(probe)
        missed = math.floor((now - self._next_due) / self.period_s)
        self._next_due += (missed + 1) * self.period_s
        return probes

    def on_echo(
        self,
        dst: str,
        probe_id: int,
        t_remote_recv_s: float,
        now: float,
        t_remote_reply_s: float | None = None,
    ) -> ProbeResult | None:
        """Match an echo from ``dst`` arriving at ``now`` [s] to its probe.

        Returns:
            The result, or ``None`` for an echo of a probe already answered or
            expired (duplicates and late echoes are normal on a lossy link).

        Raises:
            ProtocolError: a probe id never sent, sent to another peer, or stamps
                out of order. A refused echo changes nothing.
        """
        probe = self._outstanding.get(probe_id)
        if probe is None:
            if isinstance(probe_id, int) and 0 <= probe_id < self._next_id:
                self.stale_echoes += 1
                return None
            raise ProtocolError(
                f"{self.party}: echo for probe id {probe_id!r}, which was never sent "
                f"(ids sent: 0..{self._next_id - 1})"
            )
        if probe.dst != dst:
            raise ProtocolError(
                f"{self.party}: echo for probe {probe_id} came from {dst!r}, "
                f"but it was sent to {probe.dst!r}"
            )
        now = _finite(now, "now")
        _finite(t_remote_recv_s, "t_remote_recv_s")
        if now < probe.t_send_s:
            raise ProtocolError(
                f"{self.party}: echo of probe {probe_id} at {now!r} s precedes its send "
                f"time {probe.t_send_s!r} s"
            )
        if t_remote_reply_s is not None and t_remote_reply_s < t_remote_recv_s:
            raise ProtocolError(
                f"{self.party}: peer {dst!r} replied at {t_remote_reply_s!r} s, before it "
                f"received probe {probe_id} at {t_remote_recv_s!r} s"
            )
        del self._outstanding[probe_id]
        self.answered += 1
        return ProbeResult(
            src=self.party,
            dst=dst,
            probe_id=probe_id,
            t_send_s=probe.t_send_s,
            t_remote_recv_s=float(t_remote_recv_s),
            t_remote_reply_s=None if t_remote_reply_s is None else float(t_remote_reply_s),
            t_recv_s=now,
        )
