"""Tests of a console's delay upkeep: the bound of a link follows every new sample."""

from __future__ import annotations

import pytest

from mmteleop.console.agent.delay_upkeep import DelayUpkeep
from mmteleop.console.agent.settings import AgentSettings
from mmteleop.console.rules.threshold import MIN_CHANGES, delay_bound
from mmteleop.estimators import RunningMax
from mmteleop.method import ThresholdRule


@pytest.mark.parametrize("rule", list(ThresholdRule))
def test_bound_follows_each_new_sample(rule: ThresholdRule) -> None:
    """bound() is kept between samples (it is asked many times per plan); every new
    sample of the link is seen at once, and the kept value is the one a fresh
    computation gives."""
    up = DelayUpkeep("c1", ["c1"], ["g1"], "S", AgentSettings(threshold=rule), RunningMax)
    m = up.matrix
    assert up.bound("g1") is None  # not measured
    delays = [0.50, 0.52, 0.49, 0.55, 0.60, 0.58, 0.70, 0.65, 0.90, 0.62]
    for i, d in enumerate(delays):
        t = 1.0 + i
        m.observe_delay("c1", "g1", d, now=t + d, sent_at=t)
        est = m.get("c1", "g1")
        assert est is not None
        if rule is ThresholdRule.PAPER:
            want: float | None = est
        elif m.drift_samples("c1", "g1") < MIN_CHANGES:
            want = None
        else:
            want = delay_bound(est, m.recent("c1", "g1"), m.drift("c1", "g1"))
        assert up.bound("g1") == want
        assert up.bound("g1") == want  # asked again: the kept value
    assert up.bound("g1") is not None
