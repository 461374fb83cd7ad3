"""Clocks of the parties and NTP-style offset estimation.

The method assumes a common time base ``t_0`` for all parties (docs/method.md,
"Time base"); the paper assumes it is perfect. Here every party may run its own
clock:

- :class:`PartyClock` maps true time (the common base) to a party's local time,
  with a constant offset and an optional drift.
- :class:`SyncExchange` is one four-stamp exchange (``t1`` local send, ``t2``
  remote receive, ``t3`` remote reply, ``t4`` local receive) giving an offset
  ``((t2 - t1) + (t3 - t4)) / 2`` and a round-trip delay
  ``(t4 - t1) - (t3 - t2)``.
- :class:`OffsetEstimator` keeps the last N exchanges and reports the offset of
  the one with the smallest round-trip delay (minimum-delay filter), with the
  error bound ``rtt / 2``: whatever the split of the round trip between the two
  directions, the true offset lies within that bound of the estimate (exact
  without drift).

Sign convention: an offset is always **remote clock minus local clock** [s], so
``remote_time = local_time + offset_s``. Nothing here assumes perfect sync: an
estimator with no exchanges refuses to give an estimate.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from mmteleop.checks import finite
from mmteleop.errors import ConfigError, ProtocolError

_ROUND_OFF_S = 1e-9
"""Negative round trips up to this size [s] are float round-off, read as 0."""


@dataclass(frozen=True)
class PartyClock:
    """A party's local clock: ``local = offset_s + (1 + drift_ppm * 1e-6) * true``.

    Attributes:
        offset_s: local minus true time at true time 0 [s].
        drift_ppm: rate error [parts per million]; positive runs fast.
    """

    offset_s: float = 0.0
    drift_ppm: float = 0.0

    def __post_init__(self) -> None:
        finite(self.offset_s, "offset_s")
        finite(self.drift_ppm, "drift_ppm")
        if self.drift_ppm <= -1e6:
            raise ConfigError(
                f"drift_ppm must be > -1e6 (a clock that runs), got {self.drift_ppm!r}"
            )

    @property
    def rate(self) -> float:
        """Local seconds per true second."""
        return 1.0 + self.drift_ppm * 1e-6

    def local_time(self, true_s: float) -> float:
        """Local reading [s] at true time ``true_s`` [s]."""
        return self.offset_s + self.rate * true_s

    def true_time(self, local_s: float) -> float:
        """True time [s] at which this clock reads ``local_s`` [s]."""
        return (local_s - self.offset_s) / self.rate

    def offset_to(self, other: PartyClock, true_s: float) -> float:
        """``other`` minus this clock at true time ``true_s`` [s] (what sync estimates)."""
        return other.local_time(true_s) - self.local_time(true_s)


@dataclass(frozen=True)
class SyncExchange:
    """One four-stamp time exchange, local party <-> remote party.

    Attributes:
        t1_s: request sent, local clock [s].
        t2_s: request received, remote clock [s].
        t3_s: reply sent, remote clock [s].
        t4_s: reply received, local clock [s].
    """

    t1_s: float
    t2_s: float
    t3_s: float
    t4_s: float

    def __post_init__(self) -> None:
        for name in ("t1_s", "t2_s", "t3_s", "t4_s"):
            finite(getattr(self, name), name, ProtocolError)
        if self.t4_s < self.t1_s:
            raise ProtocolError(
                f"reply received (t4_s={self.t4_s!r}) before the request was sent "
                f"(t1_s={self.t1_s!r}) on the local clock"
            )
        if self.t3_s < self.t2_s:
            raise ProtocolError(
                f"reply sent (t3_s={self.t3_s!r}) before the request was received "
                f"(t2_s={self.t2_s!r}) on the remote clock"
            )
        if self._raw_round_trip_s < -_ROUND_OFF_S:
            raise ProtocolError(
                f"round-trip delay {self._raw_round_trip_s!r} s is negative: the remote "
                f"processing time ({self.t3_s - self.t2_s!r} s) exceeds the local "
                f"span ({self.t4_s - self.t1_s!r} s)"
            )

    @property
    def offset_s(self) -> float:
        """Offset estimate, remote minus local [s]: ``((t2-t1) + (t3-t4)) / 2``."""
        return ((self.t2_s - self.t1_s) + (self.t3_s - self.t4_s)) / 2.0

    @property
    def _raw_round_trip_s(self) -> float:
        return (self.t4_s - self.t1_s) - (self.t3_s - self.t2_s)

    @property
    def round_trip_s(self) -> float:
        """Time on the wire, both ways [s]: ``(t4-t1) - (t3-t2)`` (round-off clipped to 0)."""
        return max(self._raw_round_trip_s, 0.0)


@dataclass(frozen=True)
class OffsetEstimate:
    """An offset estimate with its error bound.

    Attributes:
        offset_s: remote minus local clock [s].
        error_bound_s: the true offset lies in ``offset_s +/- error_bound_s`` [s].
        round_trip_s: round-trip delay of the exchange the estimate comes from [s].
        exchanges: number of exchanges the filter chose from.
    """

    offset_s: float
    error_bound_s: float
    round_trip_s: float
    exchanges: int

    @property
    def low_s(self) -> float:
        """Smallest offset consistent with the exchange [s]."""
        return self.offset_s - self.error_bound_s

    @property
    def high_s(self) -> float:
        """Largest offset consistent with the exchange [s]."""
        return self.offset_s + self.error_bound_s

    def contains(self, offset_s: float) -> bool:
        """Whether ``offset_s`` lies inside the error bound."""
        return self.low_s <= offset_s <= self.high_s


class OffsetEstimator:
    """Minimum-delay filter over the last ``window`` exchanges with one remote party.

    Args:
        window: how many recent exchanges to keep (>= 1).
    """

    def __init__(self, window: int = 8) -> None:
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise ConfigError(f"window must be an integer >= 1, got {window!r}")
        self._window = window
        self._exchanges: deque[SyncExchange] = deque(maxlen=window)
        self._total = 0

    @property
    def window(self) -> int:
        """Number of exchanges kept."""
        return self._window

    @property
    def ready(self) -> bool:
        """Whether at least one exchange has been recorded."""
        return bool(self._exchanges)

    @property
    def total_exchanges(self) -> int:
        """Exchanges recorded since construction (including those dropped)."""
        return self._total

    def add(self, exchange: SyncExchange) -> OffsetEstimate:
        """Record an exchange and return the updated estimate."""
        self._exchanges.append(exchange)
        self._total += 1
        return self.estimate()

    def add_stamps(self, t1_s: float, t2_s: float, t3_s: float, t4_s: float) -> OffsetEstimate:
        """Record an exchange given by its four stamps (see :class:`SyncExchange`)."""
        return self.add(SyncExchange(t1_s, t2_s, t3_s, t4_s))

    def estimate(self) -> OffsetEstimate:
        """The offset of the kept exchange with the smallest round trip.

        Ties go to the most recent exchange.

        Raises:
            ProtocolError: no exchange has been recorded yet.
        """
        if not self._exchanges:
            raise ProtocolError(
                "no time-sync exchange recorded yet: the clock offset is unknown "
                "(add an exchange before asking for an estimate)"
            )
        best = self._exchanges[-1]
        for ex in reversed(self._exchanges):
            if ex.round_trip_s < best.round_trip_s:
                best = ex
        return OffsetEstimate(
            offset_s=best.offset_s,
            error_bound_s=best.round_trip_s / 2.0,
            round_trip_s=best.round_trip_s,
            exchanges=len(self._exchanges),
        )

    def to_remote(self, local_s: float) -> float:
        """Convert a local time [s] to the remote clock using the estimate."""
        return local_s + self.estimate().offset_s

    def to_local(self, remote_s: float) -> float:
        """Convert a remote time [s] to the local clock using the estimate."""
        return remote_s - self.estimate().offset_s
