"""Delay estimators (the paper's Eq. 13 and a sliding window) and the one-way delay.

Each delay sample of a directed pair updates its estimate through a policy
(:class:`DelayEstimator`):

- :class:`RunningMax` is the paper's rule ``tau = max(tau, dt)`` (Eq. 13, 15, 16);
  it never recovers from a spike.
- :class:`SlidingWindowMax` is the maximum over the samples of the last
  ``window_s`` seconds; after a spike it comes back down.

A sample is ``dt = t_recv - t_send``, less the receiver-minus-sender clock offset
when one is known (:func:`one_way_delay`).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from enum import StrEnum
from typing import Protocol

from mmteleop.checks import finite
from mmteleop.errors import ConfigError, ProtocolError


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
        finite(t_recv_s, "t_recv_s", ProtocolError)
        - finite(t_send_s, "t_send_s", ProtocolError)
        - finite(offset_s, "offset_s", ProtocolError)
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
    delay_s = finite(delay_s, "delay_s", ProtocolError)
    if delay_s < 0:
        raise ProtocolError(f"delay sample {delay_s!r} s is negative; a delay is >= 0")
    return delay_s, finite(now, "now", ProtocolError)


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
            self._advance(finite(now, "now", ProtocolError))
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
