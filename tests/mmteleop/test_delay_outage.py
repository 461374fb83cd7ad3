"""A held burst is not a delay: the estimates through an outage (docs/method.md, "Real links")."""

from __future__ import annotations

import pytest

from mmteleop.delays import DARK_GAP_S, DelayMatrix
from mmteleop.estimators import RunningMax, SlidingWindowMax

BASE_S = 1.0  # [s] the link's delay outside the outage
T0, T1 = 30.0, 90.0  # [s] the link is dark (mode hold) for sends in [T0, T1)


def _samples() -> list[tuple[float, float]]:
    """(send time, arrival time) of a probe every second, held through [T0, T1) and
    delivered in order after T1, as a TCP link returning from an outage would."""
    out = []
    for k in range(150):
        t = float(k)
        arrival = T1 + BASE_S + 0.001 * (t - T0) if T0 <= t < T1 else t + BASE_S
        out.append((t, arrival))
    return sorted(out, key=lambda x: x[1])


@pytest.mark.parametrize("estimator", [RunningMax, lambda: SlidingWindowMax(30.0)])
def test_a_held_burst_does_not_enter_the_estimate(estimator: object) -> None:
    """The burst's samples (delays up to T1 - T0) are counted as held; the estimate
    stays at the link's level, under the paper's running maximum (Eq. 13) too."""
    m = DelayMatrix(["c1"], ["g1"], estimator=estimator)  # type: ignore[arg-type]
    for sent, arrival in _samples():
        m.observe("c1", "g1", sent, arrival, arrival)
    stat = m.stat("c1", "g1")
    assert stat is not None
    assert stat.estimate_s == pytest.approx(BASE_S, abs=0.1)
    assert m.held("c1", "g1") >= (T1 - T0) - BASE_S - 1  # every message in flight


def test_a_slow_link_without_a_dark_spell_is_a_delay() -> None:
    """Delays that grow without a silence are delays: the estimate follows them."""
    m = DelayMatrix(["c1"], ["g1"])
    for k in range(100):
        d = BASE_S + 0.2 * k  # grows by 0.2 s per second: arrivals 1.2 s apart
        m.observe("c1", "g1", float(k), k + d, k + d)
    stat = m.stat("c1", "g1")
    assert stat is not None and stat.estimate_s == pytest.approx(BASE_S + 0.2 * 99)
    assert m.held("c1", "g1") == 0 and DARK_GAP_S > 1.2
