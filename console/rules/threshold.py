"""The delay threshold ``tau_T`` and the bounds of ``k_p`` (Eqs. 12, 21, 22, 27).

``tau_T = k_p * tau_p^u`` (Eq. 21) with ``1 < k_p <= 1 + max_y(tau_p^y) / tau_p^u``
(Eq. 22, y: the auxiliaries); in the MM/SS system mode Eq. 27 bounds ``k_p`` by the
primary's delays to *all* other consoles. :func:`admissible_k_p` lists the union of
admissible intervals, for error messages and for choosing ``k_p``. How the bounds
and the roles (Eq. 20) depend on each other is in :mod:`mmteleop.console.rules.roles`.

The margin rule (:class:`ThresholdRule`, docs/method.md "Delay threshold"). Eq. 22
caps ``k_p`` so that commands are not planned further ahead than the auxiliaries
need; with consoles next door (``tau_c ~ 0``) it leaves ``k_p ~ 1`` and no room for
a fluctuating uplink. The threshold must still be an upper bound of the uplink
delay, and a console learns its uplink delay only a probe round trip after the
fact: a drifting link moves on meanwhile. So :data:`ThresholdRule.MARGIN` (the
default) takes

    tau_T = max(k_p * tau_u, B_u),   B_u = max(tau_u, d_u + DRIFT_FACTOR * r_u)

with ``tau_u`` the estimate (Eq. 13), ``d_u`` the largest delay of the messages
sent in the last half minute before the most recent one whose delay is known
(``DelayMatrix.recent``), and ``r_u`` the root-mean-square change of the delay
over one information age seen lately (``DelayMatrix.drift``: the fluctuation
actually observed). :data:`ThresholdRule.PAPER` is Eq. 21 alone. The same bound
(:func:`delay_bound`) is used wherever a console must be sure a message arrives in
time (an auxiliary's commands to the primary).

All times and delays are in seconds, in the common time base.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

from mmteleop.errors import ConfigError
from mmteleop.method import ThresholdRule

__all__ = [
    "DRIFT_FACTOR",
    "MIN_CHANGES",
    "admissible_k_p",
    "delay_bound",
    "k_p_bounds",
    "k_p_bounds_system",
    "tau_threshold",
    "threshold_floor",
]

DRIFT_FACTOR = 5.0
"""How many typical changes (root mean square) a delay bound adds to the recent
delays. The RMS is estimated from a few minutes of a link whose changes over one
information age overlap: from about ``DRIFT_WINDOW_S / age`` independent ones (a
dozen or two), so it can be some 20 % low; five estimated sigmas cover four true
ones, a bound that roughly Gaussian changes exceed for fewer than one message in
10^4."""


MIN_CHANGES = 5
"""Changes of a link's delay the margin rule needs before it trusts its bound: until
then a console plans nothing over that link (the first probes come back one round
trip late, and the drift of the delay is still unknown)."""


def delay_bound(estimate_s: float, recent_s: float | None, drift_s: float) -> float:
    """An upper bound of a link's delay [s] (module docstring): the estimate, or the
    recent delays plus ``DRIFT_FACTOR`` typical changes, whichever is larger."""
    est = check_delay("estimate_s", estimate_s)
    drift = check_delay("drift_s", drift_s)
    if recent_s is None:
        return est
    return max(est, check_delay("recent_s", recent_s) + DRIFT_FACTOR * drift)


def threshold_floor(
    rule: ThresholdRule, tau_u_s: float, recent_s: float | None, drift_s: float
) -> float:
    """The lowest ``tau_T`` [s] the rule allows (0 for :data:`ThresholdRule.PAPER`)."""
    if rule is ThresholdRule.PAPER:
        return 0.0
    return delay_bound(tau_u_s, recent_s, drift_s)


# --------------------------------------------------------------------------- checks


def check_delay(name: str, value_s: float) -> float:
    """A one-way delay: finite and >= 0 [s]."""
    value = float(value_s)
    if not math.isfinite(value) or value < 0.0:
        raise ConfigError(f"{name} must be a finite delay >= 0 s, got {value_s!r}")
    return value


def check_uplink(tau_pu_s: float) -> float:
    """The primary's uplink delay: finite and > 0 [s] (it divides Eq. 22)."""
    value = float(tau_pu_s)
    if not math.isfinite(value) or value <= 0.0:
        raise ConfigError(f"tau_pu_s must be a finite uplink delay > 0 s, got {tau_pu_s!r}")
    return value


def check_threshold(tau_T_s: float) -> float:
    """A delay threshold: finite and > 0 [s]."""
    value = float(tau_T_s)
    if not math.isfinite(value) or value <= 0.0:
        raise ConfigError(f"tau_T_s must be a finite threshold > 0 s, got {tau_T_s!r}")
    return value


def check_time(name: str, value_s: float) -> float:
    """A time stamp in the common time base: finite [s]."""
    value = float(value_s)
    if not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite time in s, got {value_s!r}")
    return value


def check_delays(name: str, delays_s: Mapping[str, float]) -> dict[str, float]:
    return {cid: check_delay(f"{name}[{cid!r}]", d) for cid, d in delays_s.items()}


def fmt_intervals(intervals: Iterable[tuple[float, float]]) -> str:
    return " U ".join(f"({lo:.6g}, {hi:.6g}]" for lo, hi in intervals)


# ------------------------------------------------------------------- Eqs. 21, 22, 27


def tau_threshold(k_p: float, tau_pu_s: float) -> float:
    """Delay threshold ``tau_T = k_p * tau_p^u`` (Eq. 21).

    Args:
        k_p: Threshold coefficient (finite, > 0; Eq. 22 is checked elsewhere).
        tau_pu_s: Primary -> object uplink delay [s], > 0.

    Returns:
        ``tau_T`` [s].
    """
    k = float(k_p)
    if not math.isfinite(k) or k <= 0.0:
        raise ConfigError(f"k_p must be finite and > 0, got {k_p!r}")
    return k * check_uplink(tau_pu_s)


def _bounds(tau_pu_s: float, delays_s: Mapping[str, float], what: str) -> tuple[float, float]:
    tau_u = check_uplink(tau_pu_s)
    delays = check_delays(what, delays_s)
    if not delays:
        raise ConfigError(
            f"{what} is empty: the k_p upper bound needs at least one console delay "
            "(pass all other group consoles' delays when no console is an auxiliary)"
        )
    return 1.0, 1.0 + max(delays.values()) / tau_u


def k_p_bounds(tau_pu_s: float, tau_py_s: Mapping[str, float]) -> tuple[float, float]:
    """Eq. 22 bounds on ``k_p``: ``(1, 1 + max_y tau_p^y / tau_p^u]``.

    Args:
        tau_pu_s: Primary -> object uplink delay [s], > 0.
        tau_py_s: Primary -> auxiliary ``y`` delays [s]. With no auxiliaries pass the
            delays to all other group consoles (the rule :func:`assign_roles` uses);
            an empty mapping is refused because the bound would be infinite.

    Returns:
        ``(low_exclusive, high_inclusive)``.
    """
    return _bounds(tau_pu_s, tau_py_s, "tau_py_s")


def k_p_bounds_system(tau_pu_s: float, tau_p_all_s: Mapping[str, float]) -> tuple[float, float]:
    """Eq. 27 bounds on ``k_p`` in MM/SS system mode (Eqs. 25-27).

    Args:
        tau_pu_s: Primary -> object uplink delay [s], > 0.
        tau_p_all_s: Primary -> console delays [s] for *every other* console of the
            system (the primary itself excluded), non-empty.

    Returns:
        ``(low_exclusive, high_inclusive)`` = ``(1, 1 + max_x tau_p^x / tau_p^u)``.
    """
    return _bounds(tau_pu_s, tau_p_all_s, "tau_p_all_s")


def check_in_bounds(k_p: float, bounds: tuple[float, float], eq: str, extra: str = "") -> None:
    low, high = bounds
    k = float(k_p)
    if not (math.isfinite(k) and low < k <= high):
        raise ConfigError(f"k_p = {k_p!r} is outside the {eq} range ({low:.6g}, {high:.6g}]{extra}")


def admissible_k_p(tau_pu_s: float, tau_p_to_s: Mapping[str, float]) -> list[tuple[float, float]]:
    """Every ``k_p`` that :func:`assign_roles` accepts, as disjoint intervals.

    Let ``d_1 <= ... <= d_n`` be the primary -> console delays and ``u = tau_p^u``.
    ``tau_T`` in ``(d_i, d_{i+1}]`` makes the ``i`` nearest consoles auxiliaries,
    and Eq. 22 then caps ``tau_T`` at ``u + d_i``; ``tau_T <= d_1`` (no auxiliary)
    is capped only by ``k_p > 1``.

    Args:
        tau_pu_s: Primary -> object uplink delay [s], > 0.
        tau_p_to_s: Primary -> other group console delays [s], non-empty.

    Returns:
        Sorted, merged ``(low_exclusive, high_inclusive)`` intervals of ``k_p``.
    """
    tau_u = check_uplink(tau_pu_s)
    delays = sorted(set(check_delays("tau_p_to_s", tau_p_to_s).values()))
    if not delays:
        raise ConfigError("tau_p_to_s is empty: an MM/SS group needs consoles besides the primary")
    # Candidate tau_T intervals (lo, hi]: no auxiliary, then each prefix of nearest consoles.
    candidates = [(0.0, delays[0])]
    for i, d_i in enumerate(delays):
        nxt = delays[i + 1] if i + 1 < len(delays) else math.inf
        candidates.append((d_i, min(nxt, tau_u + d_i)))
    intervals: list[tuple[float, float]] = []
    for lo_s, hi_s in candidates:
        lo, hi = max(lo_s / tau_u, 1.0), hi_s / tau_u
        if hi <= lo:
            continue
        if intervals and intervals[-1][1] >= lo:
            intervals[-1] = (intervals[-1][0], max(intervals[-1][1], hi))
        else:
            intervals.append((lo, hi))
    return intervals
