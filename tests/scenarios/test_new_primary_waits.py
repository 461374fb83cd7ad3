"""A new primary waits for its members' estimates before it announces roles.

Announcing roles without a present but not yet measured member gave a ``tau_T`` too
short for it: in paper group 5 (R <= 1 for every console) c3's mean |E| over 120 s was
360 mdeg, with a 15 deg peak. The paper's finding 1 (flat: every period's mean below
10 mdeg, scenarios/report/findings.py) must hold for every console.
"""

from __future__ import annotations

from mmteleop.scenarios.schema.config import load_scenario, resolve_scenario
from mmteleop.scenarios.scoring.metrics import compute_metrics
from mmteleop.scenarios.virtual.runner import VirtualRun

FLAT_MDEG = 10.0  # the paper's flat level, 1e-2 deg (finding 1)


def test_every_console_of_group_5_stays_flat() -> None:
    sc = load_scenario(resolve_scenario("paper/group5")).with_duration(120.0)
    m = compute_metrics(VirtualRun(sc).run().freeze())
    for c in m.consoles:
        assert c.r is not None and c.r <= 1.0
        periods = c.e_ma_abs_mdeg
        assert all(e is not None and e < FLAT_MDEG for e in periods), (c.console, periods)
