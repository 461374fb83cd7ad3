"""Delay probes (Eqs. 13-16): when to probe which peer, and matching echoes to probes.

Each probe carries its send stamp ``t_send``; the peer stamps its receive time (and,
optionally, its reply time) and echoes it back. The echo gives the forward leg, with
a reply stamp the return leg too, and an NTP exchange for :mod:`mmteleop.timesync`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

from mmteleop.checks import finite
from mmteleop.errors import ConfigError, ProtocolError
from mmteleop.estimators import one_way_delay
from mmteleop.timesync import SyncExchange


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
        warmup_answers: until every peer has answered this many probes, rounds come
            every ``warmup_period_s`` instead (a console needs a few samples of each
            link before it can bound its delay).
        warmup_period_s: time between rounds while warming up [s] (default: a fifth
            of ``period_s``).
    """

    def __init__(
        self,
        party: str,
        peers: Sequence[str],
        period_s: float,
        start_s: float = 0.0,
        timeout_s: float | None = None,
        *,
        warmup_answers: int = 0,
        warmup_period_s: float | None = None,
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
        self._next_due = finite(start_s, "start_s", ConfigError)
        self._next_id = 0
        self._outstanding: dict[int, Probe] = {}
        self.answered = 0
        self.expired = 0
        self.stale_echoes = 0
        if warmup_answers < 0:
            raise ConfigError(f"warmup_answers must be >= 0, got {warmup_answers!r}")
        warm = self.period_s / 5 if warmup_period_s is None else float(warmup_period_s)
        if not (math.isfinite(warm) and 0 < warm <= self.period_s):
            raise ConfigError(
                f"warmup_period_s must be in (0, period_s = {self.period_s!r}], "
                f"got {warmup_period_s!r}"
            )
        self.warmup_period_s = warm
        self._warm = warmup_answers
        self._answered_by: dict[str, int] = dict.fromkeys(self.peers, 0)

    @property
    def warming_up(self) -> bool:
        """Whether some peer has answered fewer than ``warmup_answers`` probes."""
        return self._warm > 0 and min(self._answered_by.values()) < self._warm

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
        now = finite(now, "now", ProtocolError)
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
        period = self.warmup_period_s if self.warming_up else self.period_s
        missed = math.floor((now - self._next_due) / period)
        self._next_due += (missed + 1) * period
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
        now = finite(now, "now", ProtocolError)
        finite(t_remote_recv_s, "t_remote_recv_s", ProtocolError)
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
        self._answered_by[dst] += 1
        return ProbeResult(
            src=self.party,
            dst=dst,
            probe_id=probe_id,
            t_send_s=probe.t_send_s,
            t_remote_recv_s=float(t_remote_recv_s),
            t_remote_reply_s=None if t_remote_reply_s is None else float(t_remote_reply_s),
            t_recv_s=now,
        )
